//! The ratings in SQLite: one row per rater, scene and method, written in a transaction
//! that is committed (and synced, `synchronous=FULL` in WAL mode) before the page is told.
//! What the server acknowledged survives its being killed; a second answer for the same
//! image is not counted.

use rusqlite::{Connection, OptionalExtension, params};
use std::path::Path;

/// A rating as stored.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Rating {
    pub rater: String,
    pub scene: String,
    pub method: String,
    pub rating: u8,
    /// When it was given, RFC 3339 UTC.
    pub at: String,
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("the ratings database `{path}`: {source}")]
    Sql {
        path: String,
        source: rusqlite::Error,
    },
}

pub struct Store {
    conn: Connection,
    path: String,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS raters (
    id TEXT PRIMARY KEY,
    started TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS ratings (
    rater TEXT NOT NULL REFERENCES raters(id),
    scene TEXT NOT NULL,
    method TEXT NOT NULL,
    rating INTEGER NOT NULL CHECK (rating BETWEEN 1 AND 10),
    at TEXT NOT NULL,
    UNIQUE (rater, scene, method)
);
";

impl Store {
    /// Opens (or creates) the database at `path`.
    pub fn open(path: &Path) -> Result<Store, StoreError> {
        let name = path.display().to_string();
        let sql = |source| StoreError::Sql {
            path: name.clone(),
            source,
        };
        let conn = Connection::open(path).map_err(sql)?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(sql)?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(sql)?;
        conn.pragma_update(None, "foreign_keys", "ON")
            .map_err(sql)?;
        conn.execute_batch(SCHEMA).map_err(sql)?;
        Ok(Store { conn, path: name })
    }

    fn sql(&self, source: rusqlite::Error) -> StoreError {
        StoreError::Sql {
            path: self.path.clone(),
            source,
        }
    }

    /// Records a new rater.
    pub fn add_rater(&mut self, id: &str, at: &str) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT OR IGNORE INTO raters (id, started) VALUES (?1, ?2)",
                params![id, at],
            )
            .map(|_| ())
            .map_err(|e| self.sql(e))
    }

    pub fn has_rater(&self, id: &str) -> Result<bool, StoreError> {
        self.conn
            .query_row(
                "SELECT 1 FROM raters WHERE id = ?1",
                params![id],
                |_| Ok(()),
            )
            .optional()
            .map(|r| r.is_some())
            .map_err(|e| self.sql(e))
    }

    /// Stores a rating, committed before it returns; `false` when this rater had already
    /// rated this image (the first answer stands).
    pub fn rate(&mut self, r: &Rating) -> Result<bool, StoreError> {
        let tx = self.conn.transaction().map_err(|e| StoreError::Sql {
            path: self.path.clone(),
            source: e,
        })?;
        let added = tx
            .execute(
                // Only the second answer for an image is let go; a CHECK still fails (OR IGNORE
                // would drop an out-of-range rating silently).
                "INSERT INTO ratings (rater, scene, method, rating, at) VALUES (?1, ?2, ?3, ?4, ?5)
                 ON CONFLICT (rater, scene, method) DO NOTHING",
                params![r.rater, r.scene, r.method, r.rating, r.at],
            )
            .and_then(|n| tx.commit().map(|()| n == 1));
        added.map_err(|e| self.sql(e))
    }

    /// The (scene, method) pairs `rater` has rated.
    pub fn rated(&self, rater: &str) -> Result<Vec<(String, String)>, StoreError> {
        let mut q = self
            .conn
            .prepare("SELECT scene, method FROM ratings WHERE rater = ?1")
            .map_err(|e| self.sql(e))?;
        let rows = q
            .query_map(params![rater], |r| Ok((r.get(0)?, r.get(1)?)))
            .and_then(|rows| rows.collect::<Result<Vec<_>, _>>());
        rows.map_err(|e| self.sql(e))
    }

    /// Every rating, in the order given.
    pub fn ratings(&self) -> Result<Vec<Rating>, StoreError> {
        let mut q = self
            .conn
            .prepare("SELECT rater, scene, method, rating, at FROM ratings ORDER BY rowid")
            .map_err(|e| self.sql(e))?;
        let rows = q
            .query_map([], |r| {
                Ok(Rating {
                    rater: r.get(0)?,
                    scene: r.get(1)?,
                    method: r.get(2)?,
                    rating: r.get(3)?,
                    at: r.get(4)?,
                })
            })
            .and_then(|rows| rows.collect::<Result<Vec<_>, _>>());
        rows.map_err(|e| self.sql(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rating(rater: &str, scene: &str, method: &str, rating: u8) -> Rating {
        Rating {
            rater: rater.into(),
            scene: scene.into(),
            method: method.into(),
            rating,
            at: "2026-12-21T00:00:00Z".into(),
        }
    }

    #[test]
    fn a_rating_is_kept_once_and_survives_reopening() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("study.sqlite");
        let mut s = Store::open(&path).unwrap();
        s.add_rater("r1", "2026-12-21T00:00:00Z").unwrap();
        assert!(s.has_rater("r1").unwrap() && !s.has_rater("r2").unwrap());
        assert!(s.rate(&rating("r1", "dining-1", "geometric", 7)).unwrap());
        // The same image again, another answer: the first stands.
        assert!(!s.rate(&rating("r1", "dining-1", "geometric", 2)).unwrap());
        assert!(s.rate(&rating("r1", "dining-1", "dall-e-bot", 10)).unwrap());
        drop(s);
        let s = Store::open(&path).unwrap();
        let all = s.ratings().unwrap();
        assert_eq!(all.len(), 2);
        assert_eq!(all[0].rating, 7);
        assert_eq!(s.rated("r1").unwrap().len(), 2);
    }

    #[test]
    fn the_database_refuses_what_the_server_would_never_send() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Store::open(&dir.path().join("s.sqlite")).unwrap();
        // No such rater.
        assert!(s.rate(&rating("ghost", "a", "b", 5)).is_err());
        s.add_rater("r1", "t").unwrap();
        // Out of range.
        assert!(s.rate(&rating("r1", "a", "b", 11)).is_err());
        assert!(s.rate(&rating("r1", "a", "b", 0)).is_err());
        assert!(s.ratings().unwrap().is_empty());
    }
}
