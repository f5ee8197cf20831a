//! `GET /api/v1/storage`: what an instructor or the lab's IT needs to plan the disk: free
//! space and the watermark, the database and WAL sizes, what a minute of record costs, the
//! retention and quota settings, and what each owner's records take.

use axum::extract::State;
use axum::Json;

use super::error::{ApiResult, Problem};
use crate::dto::{OwnerUsageDto, StorageDto};
use crate::state::AppState;
use crate::store::db::wal_limit;
use crate::store::space::{BYTES_PER_RECORD, BYTES_PER_SAMPLE};

/// The data directory's figures.
#[utoipa::path(get, path = "/api/v1/storage", tag = "service",
    responses((status = 200, body = StorageDto, description = "Space, sizes, settings and usage per owner"),
        (status = 500, body = Problem, content_type = "application/problem+json", description = "The database could not be read")))]
pub async fn storage(
    State(state): State<AppState>,
    axum::Extension(p): axum::Extension<crate::auth::Principal>,
) -> ApiResult<Json<StorageDto>> {
    super::access::require_staff(&p)?;
    let store = state.jobs.store();
    let space = store.space();
    let o = store.options();
    let (database_bytes, wal_bytes) = store.file_sizes();
    let owners = store
        .usage()
        .await?
        .into_iter()
        .map(|(owner, experiments, stored_samples)| OwnerUsageDto {
            owner,
            experiments,
            stored_samples,
            bytes: stored_samples * BYTES_PER_SAMPLE + experiments * BYTES_PER_RECORD,
        })
        .collect();
    Ok(Json(StorageDto {
        data_dir: state.config.data_dir.display().to_string(),
        free_bytes: space.free().unwrap_or(0),
        min_free_bytes: space.watermark(),
        promised_bytes: space.promised(),
        reserve: space.reserve_present(),
        database_bytes,
        wal_bytes,
        wal_limit_bytes: wal_limit(o.min_free_bytes),
        bytes_per_sample: BYTES_PER_SAMPLE,
        bytes_per_minute_of_record: BYTES_PER_SAMPLE * 500 * 60,
        retention_days: o.retention_days,
        quota_bytes_per_owner: o.quota_bytes_per_owner,
        fault: store.fault().map(|(f, _)| f.as_str().to_string()),
        owners,
    }))
}
