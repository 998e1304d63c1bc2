//! The HTTP server loop of the API (issue 11): HTTP/1.1 connections served by hyper with a
//! bound on how long a client may take to send its headers and its body, and on how many
//! connections are open at once; a connection over the limit is closed at once and counted.
//! `axum::serve` has neither bound, so a client that never finishes its headers would hold a
//! connection (and a task) forever. On stop, accepting ends and open connections get a
//! bounded time to finish.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::sync::{watch, Semaphore};

/// The server's bounds (`[http]` of the gateway config).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServeLimits {
    /// From a connection's first byte (or the end of its previous request) to the end of the
    /// request's headers.
    pub header_timeout: Duration,
    /// From the end of the headers to the end of the body.
    pub body_timeout: Duration,
    /// Connections open at once.
    pub max_connections: usize,
    /// How long open connections may take to finish after the stop.
    pub shutdown_grace: Duration,
}

impl Default for ServeLimits {
    fn default() -> Self {
        ServeLimits {
            header_timeout: Duration::from_secs(10),
            body_timeout: Duration::from_secs(30),
            max_connections: 256,
            shutdown_grace: Duration::from_secs(5),
        }
    }
}

/// Counters of the server loop (read by `/metrics`).
#[derive(Debug, Default)]
pub struct ServeCounters {
    /// Connections closed at once because `max_connections` were open.
    pub refused_connections: AtomicU64,
    /// Connections whose serving ended in an error (a header timeout, a broken client).
    pub connection_errors: AtomicU64,
}

/// Serves `router` on `listener` within `limits` until `stop` turns `true`.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    limits: ServeLimits,
    counters: Arc<ServeCounters>,
    mut stop: watch::Receiver<bool>,
) -> std::io::Result<()> {
    let router = router.layer(tower_http::timeout::RequestBodyTimeoutLayer::new(
        limits.body_timeout,
    ));
    let slots = Arc::new(Semaphore::new(limits.max_connections.max(1)));
    let graceful = GracefulShutdown::new();
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout);
    loop {
        let (stream, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of file descriptors and the like: wait a little, never spin.
                    tracing::warn!(error = %e, "HTTP API: accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = async { stop.wait_for(|s| *s).await.map(drop) } => break,
        };
        let Ok(slot) = slots.clone().try_acquire_owned() else {
            let n = counters.refused_connections.fetch_add(1, Ordering::Relaxed) + 1;
            tracing::warn!(%peer, refused = n, max = limits.max_connections,
                "HTTP API: connection limit reached, connection closed");
            drop(stream);
            continue;
        };
        let service = TowerToHyperService::new(router.clone());
        let conn = builder.serve_connection(TokioIo::new(stream), service);
        let conn = graceful.watch(conn);
        let counters = counters.clone();
        tokio::spawn(async move {
            if let Err(e) = conn.await {
                counters.connection_errors.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(%peer, error = %e, "HTTP API: connection ended with an error");
            }
            drop(slot);
        });
    }
    drop(listener);
    if tokio::time::timeout(limits.shutdown_grace, graceful.shutdown())
        .await
        .is_err()
    {
        tracing::warn!("HTTP API: connections still open after the shutdown grace; closed");
    }
    Ok(())
}
