//! A realtime run's camera frames (`camera_frames`): written through the writer in small
//! batches while the run goes on, read back by the record's video routes and the MCAP export.
//! Each frame's `t` is seconds from the run's first sample, so frames and samples share one
//! time base (see `live::camera::record`).

use axum::body::Bytes;
use futures::stream::BoxStream;
use futures::StreamExt;
use sqlx::Row;

use super::db::Store;
use super::error::StoreResult;
use crate::domain::ExperimentId;

/// One frame to store.
#[derive(Debug, Clone)]
pub struct StoredFrame {
    pub seq: u32,
    /// Seconds from the run's first sample.
    pub t: f64,
    pub width: u32,
    pub height: u32,
    /// The image, JPEG.
    pub data: Bytes,
}

/// A stored frame without its image: the index a player reads first.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameInfo {
    pub seq: u32,
    pub t: f64,
    pub width: u32,
    pub height: u32,
    pub bytes: u64,
}

/// Frames read per page by [`Store::frames`].
const PAGE: i64 = 32;

impl Store {
    /// Stores `frames` of experiment `id` in one transaction (a frame already stored under
    /// its sequence number is kept as it is: a batch redone after a fault writes nothing twice).
    pub async fn insert_frames(&self, id: ExperimentId, frames: Vec<StoredFrame>) -> StoreResult<()> {
        let frames = std::sync::Arc::new(frames);
        self.write(move |c| {
            let frames = frames.clone();
            Box::pin(async move {
                for f in frames.iter() {
                    sqlx::query(
                        "INSERT OR IGNORE INTO camera_frames (experiment_id, seq, t, width, height, format, data) \
                         VALUES (?, ?, ?, ?, ?, 'jpeg', ?)",
                    )
                    .bind(id)
                    .bind(f.seq)
                    .bind(f.t)
                    .bind(f.width)
                    .bind(f.height)
                    .bind(&f.data[..])
                    .execute(&mut *c)
                    .await?;
                }
                Ok(Ok::<(), std::convert::Infallible>(()))
            })
        })
        .await?
        .map_err(|e| match e {})
    }

    /// Removes experiment `id`'s frames after `last_t` (the run's last sample); (frames, bytes)
    /// removed.
    pub async fn trim_frames(&self, id: ExperimentId, last_t: f64) -> StoreResult<(u64, u64)> {
        self.write(move |c| {
            Box::pin(async move {
                let r = sqlx::query(
                    "SELECT COUNT(*), COALESCE(SUM(length(data)), 0) FROM camera_frames WHERE experiment_id = ? AND t > ?",
                )
                .bind(id)
                .bind(last_t)
                .fetch_one(&mut *c)
                .await?;
                sqlx::query("DELETE FROM camera_frames WHERE experiment_id = ? AND t > ?")
                    .bind(id)
                    .bind(last_t)
                    .execute(&mut *c)
                    .await?;
                Ok(Ok::<_, std::convert::Infallible>((r.get::<i64, _>(0) as u64, r.get::<i64, _>(1) as u64)))
            })
        })
        .await?
        .map_err(|e| match e {})
    }

    /// The index of experiment `id`'s frames, in time order.
    pub async fn frame_index(&self, id: ExperimentId) -> StoreResult<Vec<FrameInfo>> {
        let rows = sqlx::query(
            "SELECT seq, t, width, height, length(data) FROM camera_frames WHERE experiment_id = ? ORDER BY seq",
        )
        .bind(id)
        .fetch_all(self.reader())
        .await?;
        Ok(rows
            .iter()
            .map(|r| FrameInfo {
                seq: r.get::<i64, _>(0) as u32,
                t: r.get(1),
                width: r.get::<i64, _>(2) as u32,
                height: r.get::<i64, _>(3) as u32,
                bytes: r.get::<i64, _>(4) as u64,
            })
            .collect())
    }

    /// One stored frame of experiment `id`.
    pub async fn frame(&self, id: ExperimentId, seq: u32) -> StoreResult<Option<StoredFrame>> {
        let row =
            sqlx::query("SELECT seq, t, width, height, data FROM camera_frames WHERE experiment_id = ? AND seq = ?")
                .bind(id)
                .bind(seq)
                .fetch_optional(self.reader())
                .await?;
        Ok(row.map(|r| to_frame(&r)))
    }

    /// Bytes of video kept for experiment `id`.
    pub async fn video_bytes(&self, id: ExperimentId) -> StoreResult<u64> {
        let n: i64 =
            sqlx::query_scalar("SELECT COALESCE(SUM(length(data)), 0) FROM camera_frames WHERE experiment_id = ?")
                .bind(id)
                .fetch_one(self.reader())
                .await?;
        Ok(n as u64)
    }

    /// Experiment `id`'s frames page by page, in time order (the MCAP export).
    pub fn frames(&self, id: ExperimentId) -> BoxStream<'static, StoreResult<Vec<StoredFrame>>> {
        let pool = self.reader().clone();
        futures::stream::try_unfold(Some(-1i64), move |after| {
            let pool = pool.clone();
            async move {
                let Some(after) = after else { return Ok(None) };
                let rows = sqlx::query(
                    "SELECT seq, t, width, height, data FROM camera_frames WHERE experiment_id = ? AND seq > ? \
                     ORDER BY seq LIMIT ?",
                )
                .bind(id)
                .bind(after)
                .bind(PAGE)
                .fetch_all(&pool)
                .await?;
                if rows.is_empty() {
                    return Ok(None);
                }
                let page: Vec<StoredFrame> = rows.iter().map(to_frame).collect();
                let next = (page.len() as i64 == PAGE).then(|| i64::from(page[page.len() - 1].seq));
                Ok(Some((page, next)))
            }
        })
        .boxed()
    }
}

fn to_frame(r: &sqlx::sqlite::SqliteRow) -> StoredFrame {
    StoredFrame {
        seq: r.get::<i64, _>(0) as u32,
        t: r.get(1),
        width: r.get::<i64, _>(2) as u32,
        height: r.get::<i64, _>(3) as u32,
        data: Bytes::from(r.get::<Vec<u8>, _>(4)),
    }
}
