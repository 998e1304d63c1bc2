//! A bare tokio UDP forwarder: the baseline a relay's throughput is compared with. It receives
//! datagrams on one socket and sends each, unchanged, to every target; no framing, no
//! decoding, no borelink code at all.
//!
//! ```text
//! cargo run --release -p borelink-link --example udp_forwarder -- BIND TARGET [TARGET...]
//! cargo run --release -p borelink-link --example udp_forwarder -- 127.0.0.1:7900 127.0.0.1:7901
//! ```
//! Prints the datagram and byte count every second while traffic flows; Ctrl-C ends it.

use std::net::SocketAddr;
use std::time::Duration;

use tokio::net::UdpSocket;

#[allow(dead_code)] // unused when included by relay_bench
#[tokio::main(flavor = "current_thread")]
async fn main() -> std::io::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let parse = |s: &String| -> std::io::Result<SocketAddr> {
        s.parse()
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{s}: {e}")))
    };
    if args.len() < 2 {
        eprintln!("usage: udp_forwarder BIND TARGET [TARGET...]");
        std::process::exit(2);
    }
    let bind = parse(&args[0])?;
    let targets = args[1..].iter().map(parse).collect::<Result<Vec<_>, _>>()?;
    forward(bind, targets).await
}

/// The forwarding loop (also what `relay_bench` in crates/cli measures, which includes this
/// file as a module): until Ctrl-C.
pub async fn forward(bind: SocketAddr, targets: Vec<SocketAddr>) -> std::io::Result<()> {
    let sock = UdpSocket::bind(bind).await?;
    eprintln!("forwarding {} -> {:?}", sock.local_addr()?, targets);
    let mut buf = vec![0u8; 65_536];
    let (mut n_dgrams, mut n_bytes) = (0u64, 0u64);
    let mut report = tokio::time::interval(Duration::from_secs(1));
    let mut last = 0u64;
    loop {
        tokio::select! {
            r = sock.recv_from(&mut buf) => {
                let (n, _src) = match r {
                    Ok(x) => x,
                    Err(e) => { eprintln!("recv: {e}"); continue; }
                };
                for t in &targets {
                    if let Err(e) = sock.send_to(&buf[..n], t).await {
                        eprintln!("send to {t}: {e}");
                    }
                }
                n_dgrams += 1;
                n_bytes += n as u64;
            }
            _ = report.tick() => {
                if n_dgrams != last {
                    println!("forwarded {n_dgrams} datagrams, {n_bytes} bytes");
                    last = n_dgrams;
                }
            }
            _ = tokio::signal::ctrl_c() => {
                println!("forwarded {n_dgrams} datagrams, {n_bytes} bytes");
                return Ok(());
            }
        }
    }
}
