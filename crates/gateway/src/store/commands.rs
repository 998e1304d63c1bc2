//! The seq of the last command the gateway allocated per node (table `command_seqs`), so
//! command seqs keep increasing across gateway restarts (a node refuses a seq not above the
//! last it accepted). Written before the command is signed and sent.

use borelink_proto::NodeId;
use rusqlite::{params, Connection, OptionalExtension};

use super::{StoreError, StoreReader};

/// Records `seq` as the last allocated for `node` (writer side); never lowers it.
pub(super) fn record(conn: &Connection, node: NodeId, seq: u64) -> Result<(), StoreError> {
    let seq = super::sql_int("command seq", seq)?;
    conn.prepare_cached(
        "INSERT INTO command_seqs (node, seq) VALUES (?1, ?2) \
         ON CONFLICT (node) DO UPDATE SET seq = MAX(seq, excluded.seq)",
    )?
    .execute(params![node, seq])?;
    Ok(())
}

impl StoreReader {
    /// The last command seq allocated for `node` (`None`: never one).
    pub fn command_seq(&self, node: NodeId) -> Result<Option<u64>, StoreError> {
        let v: Option<i64> = self
            .conn
            .prepare_cached("SELECT seq FROM command_seqs WHERE node = ?1")?
            .query_row([node], |r| r.get(0))
            .optional()?;
        Ok(v.map(|s| s.max(0) as u64))
    }
}

#[cfg(test)]
mod tests {
    use super::super::{tests::temp_db, Store, WriterConfig};

    #[test]
    fn the_last_seq_survives_reopening_and_never_goes_down() {
        let path = temp_db("command-seqs");
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        let store = Store::open(&path, WriterConfig::default()).unwrap();
        let h = store.handle();
        rt.block_on(async {
            h.command_seq(4, 10).await.unwrap();
            h.command_seq(4, 7).await.unwrap();
            h.command_seq(5, 1).await.unwrap();
        });
        assert_eq!(store.reader().unwrap().command_seq(4).unwrap(), Some(10));
        drop(h);
        store.close().unwrap();
        let store = Store::open(&path, WriterConfig::default()).unwrap();
        let r = store.reader().unwrap();
        assert_eq!(r.command_seq(4).unwrap(), Some(10));
        assert_eq!(r.command_seq(5).unwrap(), Some(1));
        assert_eq!(r.command_seq(6).unwrap(), None);
        let h = store.handle();
        assert!(
            rt.block_on(h.command_seq(4, u64::MAX)).is_err(),
            "beyond i64"
        );
        drop(h);
        store.close().unwrap();
    }
}
