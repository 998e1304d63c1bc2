//! `borelink keygen`: create an Ed25519 key pair for signing parameter sets (borelink-keys
//! file format). Refuses to overwrite existing key files unless `--force`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

#[derive(clap::Args)]
pub struct KeygenArgs {
    /// Directory to write `gateway.key` (secret, mode 0600) and `gateway.pub` into
    /// (created if missing).
    #[arg(long, conflicts_with_all = ["secret", "public"], required_unless_present_all = ["secret", "public"])]
    out: Option<PathBuf>,
    /// Secret key file to write (with --public instead of --out).
    #[arg(long, requires = "public")]
    secret: Option<PathBuf>,
    /// Public key file to write (with --secret instead of --out).
    #[arg(long, requires = "secret")]
    public: Option<PathBuf>,
    /// Replace existing key files.
    #[arg(long)]
    force: bool,
}

pub fn run(args: KeygenArgs) -> anyhow::Result<ExitCode> {
    let (secret, public) = match (args.out, args.secret, args.public) {
        (Some(dir), _, _) => {
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            (dir.join("gateway.key"), dir.join("gateway.pub"))
        }
        (None, Some(s), Some(p)) => (s, p),
        _ => anyhow::bail!("give --out DIR, or both --secret FILE and --public FILE"),
    };
    anyhow::ensure!(secret != public, "--secret and --public name the same file");
    // Check both before writing either, so a refusal never leaves half a new pair.
    if !args.force {
        for p in [&secret, &public] {
            anyhow::ensure!(
                !p.exists(),
                "{} already exists (refusing to overwrite a key; --force replaces it)",
                p.display()
            );
        }
    }
    let key = borelink_keys::generate();
    borelink_keys::write_signing_key(&secret, &key, args.force)?;
    borelink_keys::write_verifying_key(&public, &key.verifying_key(), args.force)?;
    println!(
        "key id {}\nsecret key: {}\npublic key: {}",
        borelink_keys::hex(&borelink_keys::key_id(&key.verifying_key())),
        secret.display(),
        public.display()
    );
    Ok(ExitCode::SUCCESS)
}
