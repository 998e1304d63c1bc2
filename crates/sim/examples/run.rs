//! Run one scenario file without the CLI (handy for profiling):
//! `cargo run --release -p borelink-sim --example run -- FILE.toml [SEED] [--json]`.

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else {
        eprintln!("usage: run FILE.toml [SEED] [--json]");
        std::process::exit(1);
    };
    let seed = args.get(1).and_then(|s| s.parse().ok());
    let sc = match borelink_sim::load(std::path::Path::new(path)) {
        Ok(sc) => sc,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    match borelink_sim::run(&sc, seed) {
        Ok(r) if args.iter().any(|a| a == "--json") => println!("{}", r.to_json()),
        Ok(r) => print!("{}", r.to_text()),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
