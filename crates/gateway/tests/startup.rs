//! Start-up refuses what cannot work (issue 11): a database whose middle pages are garbage
//! (`PRAGMA quick_check` fails) and a public key given as the signing key stop
//! `borelink_gateway::start` with an error naming the file and what is wrong.

mod common;

use std::path::Path;

use borelink_gateway::store::{Store, StoreMsg, WriterConfig};
use common::{batch, gateway_config, temp_dir};

/// Overwrites the middle third of the pages of the database at `path` with garbage (page 1,
/// the header and schema root, stays intact), after folding its WAL into the main file.
fn corrupt_middle_pages(path: &Path) {
    let conn = rusqlite::Connection::open(path).unwrap();
    conn.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(()))
        .unwrap();
    let mode: String = conn
        .query_row("PRAGMA journal_mode=DELETE", [], |r| r.get(0))
        .unwrap();
    assert_eq!(mode, "delete");
    drop(conn);
    let mut bytes = std::fs::read(path).unwrap();
    let page = match u16::from_be_bytes([bytes[16], bytes[17]]) {
        1 => 65_536,
        n => usize::from(n),
    };
    let pages = bytes.len() / page;
    assert!(pages >= 6, "only {pages} pages");
    for p in pages / 3..2 * pages / 3 {
        for (i, b) in bytes[p * page..(p + 1) * page].iter_mut().enumerate() {
            *b = (i as u8).wrapping_mul(37) ^ 0x5a;
        }
    }
    std::fs::write(path, bytes).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_database_with_garbage_in_its_middle_refuses_to_start() {
    let dir = temp_dir("startup-corrupt");
    let (config, _key) = gateway_config(&dir, "127.0.0.1:9".parse().unwrap(), "");
    let db = config.db.clone();
    {
        let db = db.clone();
        tokio::task::spawn_blocking(move || {
            let store = Store::open(&db, WriterConfig::default()).unwrap();
            let h = store.handle();
            for i in 0..20u32 {
                h.blocking_send(StoreMsg::Samples {
                    batch: batch(i * 200, 200, 0),
                    received_ms: 1,
                })
                .unwrap();
            }
            drop(h);
            store.close().unwrap();
        })
        .await
        .unwrap();
    }
    // The healthy file starts (and stops) normally.
    let gw = borelink_gateway::start(&config).await.unwrap();
    gw.shutdown().await.unwrap();
    corrupt_middle_pages(&db);
    let e = match borelink_gateway::start(&config).await {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a gateway started on a corrupt database"),
    };
    assert!(e.contains(&db.display().to_string()), "{e}");
    assert!(e.contains("failed PRAGMA quick_check: "), "{e}");
    assert!(e.contains(".recover"), "{e}");
    // Nothing was written over the damaged file: a second attempt fails the same way.
    let again = match borelink_gateway::start(&config).await {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a gateway started on a corrupt database"),
    };
    assert_eq!(again, e);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_public_key_given_as_the_signing_key_is_named_as_such() {
    let dir = temp_dir("startup-wrong-key");
    let (mut config, key) = gateway_config(&dir, "127.0.0.1:9".parse().unwrap(), "");
    let public = dir.join("gateway.pub");
    borelink_keys::write_verifying_key(&public, &key.verifying_key(), false).unwrap();
    config.signing_key = public.clone();
    let e = match borelink_gateway::start(&config).await {
        Err(e) => e.to_string(),
        Ok(_) => panic!("started with a public key as its signing key"),
    };
    assert!(
        e.contains(&format!(
            "{} is a public key, not a signing key",
            public.display()
        )),
        "{e}"
    );
    // Nothing was created: the key is read before the store is opened.
    assert!(!config.db.exists(), "{}", config.db.display());
}
