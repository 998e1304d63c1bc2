//! `borelink keygen`: create an Ed25519 key pair for signing parameter sets (borelink-keys
//! file format); with `--auth-master`, the gateway's frame-authentication master key; with
//! `--node-key N --master FILE`, node N's frame keys derived from that master. Refuses to
//! overwrite existing key files unless `--force`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

#[derive(clap::Args)]
pub struct KeygenArgs {
    /// Directory to write `gateway.key` (secret, mode 0600) and `gateway.pub` into
    /// (created if missing); with --auth-master, the directory for `auth-master.key`; with
    /// --node-key, the node key file to write.
    #[arg(long, conflicts_with_all = ["secret", "public"], required_unless_present_all = ["secret", "public"])]
    out: Option<PathBuf>,
    /// Secret key file to write (with --public instead of --out).
    #[arg(long, requires = "public")]
    secret: Option<PathBuf>,
    /// Public key file to write (with --secret instead of --out).
    #[arg(long, requires = "secret")]
    public: Option<PathBuf>,
    /// Write a frame-authentication master key (`auth-master.key` in --out DIR, mode 0600)
    /// for the gateway's `[auth] master_key`.
    #[arg(long, conflicts_with_all = ["secret", "public", "node_key"])]
    auth_master: bool,
    /// Derive node N's frame keys (its link and end-to-end keys) from --master into the file
    /// --out, for the node's `[auth] key`.
    #[arg(long, value_name = "N", requires = "master", conflicts_with_all = ["secret", "public"])]
    node_key: Option<u16>,
    /// The master key file to derive --node-key from.
    #[arg(long, value_name = "FILE", requires = "node_key")]
    master: Option<PathBuf>,
    /// Replace existing key files.
    #[arg(long)]
    force: bool,
}

fn refuse_existing(path: &std::path::Path, force: bool) -> anyhow::Result<()> {
    anyhow::ensure!(
        force || !path.exists(),
        "{} already exists (refusing to overwrite a key; --force replaces it)",
        path.display()
    );
    Ok(())
}

pub fn run(args: KeygenArgs) -> anyhow::Result<ExitCode> {
    if args.auth_master {
        let dir = args.out.context("--auth-master needs --out DIR")?;
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join("auth-master.key");
        refuse_existing(&path, args.force)?;
        let key = borelink_keys::generate_auth_master();
        borelink_keys::write_auth_master(&path, &key, args.force)?;
        println!(
            "auth master key id {}\nmaster key: {}",
            borelink_keys::hex(&key.id()),
            path.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    if let (Some(node), Some(master)) = (args.node_key, &args.master) {
        let out = args.out.context("--node-key needs --out FILE")?;
        refuse_existing(&out, args.force)?;
        let master = borelink_keys::read_auth_master(master)?;
        let keys = master.node_keys(node);
        borelink_keys::write_node_keys(&out, &keys, args.force)?;
        println!(
            "node {node}: link key id {}, end-to-end key id {}\nnode key: {}",
            borelink_keys::hex(&keys.link.id()),
            borelink_keys::hex(&keys.e2e.id()),
            out.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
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
