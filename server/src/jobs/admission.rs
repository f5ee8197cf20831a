//! Admission: a submission checked against its rig, the lease, the quotas, the stability
//! gate and the disk, then stored and queued, or refused naming the field and the reason.
//! Nothing is stored for a refused request, and no row exists without its room on disk.

use std::sync::atomic::Ordering;

use rt_core::experiment::ExperimentSpec;

use super::error::{JobError, JobResult};
use super::lease::{self, Stamp};
use super::quota;
use super::scheduler::{Jobs, ANONYMOUS};
use super::validate::{refusal, stability};
use crate::auth::Principal;
use crate::config::RigKind;
use crate::domain::ExperimentId;
use crate::dto::{DerivedGainsDto, ExperimentRequest, RunMode, StabilityDto};
use crate::live::wire::EventFrame;
use crate::rig::Rig;
use crate::store::space::record_bytes;
use crate::store::{AuditEntry, NewExperiment};

/// What an admitted submission got: its id and place, and what the gate found.
#[derive(Debug, Clone)]
pub struct Admitted {
    pub id: ExperimentId,
    /// Jobs ahead of it in its queue.
    pub queue_position: u64,
    pub stability: StabilityDto,
    pub derived: DerivedGainsDto,
    /// Realtime runs: the lease epoch they were queued under.
    pub lease_epoch: Option<u64>,
}

impl Jobs {
    /// The lease a realtime submission by `who` on `rig` joins, or why it may not.
    /// `lease_epoch` is the epoch the client believes in (header `Lease-Epoch`): a stale one
    /// is refused.
    fn lease_for(&self, rig: &str, who: &Principal, lease_epoch: Option<u64>) -> JobResult<(Stamp, u64)> {
        let l = self.leases.get(rig);
        if let Some(e) = lease_epoch {
            if e != l.epoch {
                return Err(JobError::Conflict(stale(rig, e, l.epoch)));
            }
        }
        Ok(match &l.holder {
            Some(b) if lease::holds(b, who) => (Stamp::Slot(l.epoch), l.epoch),
            Some(b) => return Err(JobError::Forbidden(lease::refusal(rig, b, false))),
            None => (Stamp::WalkUp, l.epoch),
        })
    }

    /// Whether `who` may act on `rig` now (payload, clear a fault): during a slot only its
    /// holder and instructors; a stale `Lease-Epoch` is refused.
    pub fn may_control(&self, rig: &str, who: &Principal, lease_epoch: Option<u64>) -> JobResult<u64> {
        self.lease_for(rig, who, lease_epoch).map(|(_, e)| e)
    }

    /// [`Jobs::submit_noted`] without a note or an audit entry (the unit tests').
    #[cfg(test)]
    pub async fn submit(
        &self,
        req: ExperimentRequest,
        who: &Principal,
        lease_epoch: Option<u64>,
    ) -> JobResult<Admitted> {
        self.submit_noted(req, who, lease_epoch, None, None).await
    }

    /// Validates, stores and queues a request by `who` (staff: no quota binds them, and they
    /// drive a booked rig too), under the lease epoch the client believes in, with the
    /// detail of the record's first status (`note`) and the
    /// audit-log entry of the submission (stored with the record, in one transaction; the
    /// new record's id is written where its target says [`crate::store::audit::NEW_ID`]).
    ///
    /// The request is checked in this order, each refusal naming its field: the rig, the
    /// request itself ([`Jobs::checked_spec`]), the lease, the mounted payload, the stability
    /// gate (outside the owner's admission lock: it depends on the design alone), the quotas,
    /// then the disk (room promised before the row exists).
    pub async fn submit_noted(
        &self,
        req: ExperimentRequest,
        who: &Principal,
        lease_epoch: Option<u64>,
        note: Option<String>,
        audit: Option<AuditEntry>,
    ) -> JobResult<Admitted> {
        let t0 = std::time::Instant::now();
        if self.shutting_down.load(Ordering::Acquire) {
            return Err(JobError::ShuttingDown);
        }
        let Some(rig) = self.rigs.get(&req.rig) else {
            let mut ids: Vec<&String> = self.rigs.keys().collect();
            ids.sort();
            return Err(JobError::invalid("rig", format!("must be one of {ids:?}, got {:?}", req.rig)));
        };
        let spec = checked_spec(&req, rig)?;
        let lease = match req.pacing {
            RunMode::Realtime => Some(self.lease_for(&req.rig, who, lease_epoch)?),
            // A twin run does not touch the arm, but during a slot it belongs to the slot's
            // holder like the rig does.
            RunMode::Batch if req.twin => {
                self.lease_for(&req.rig, who, lease_epoch)?;
                None
            }
            RunMode::Batch => None,
        };
        if req.pacing == RunMode::Realtime {
            mounted_payload_matches(rig, &spec)?;
        }
        // The design's verdict depends on nothing the admission lock guards: outside it.
        let stab = stability_gate(&req, rig, &spec, &self.stability).await?;
        // Check and reserve in one step: the owner's quotas are checked, and the record made
        // and queued (which is what they count), under the owner's admission lock. Where no
        // quota binds this caller, there is nothing to count and no lock: one owner's
        // submissions are then stored together (one group commit), not one commit each
        // (issue 30: 200 jobs/s from one owner was one commit at a time).
        let binds = (!who.role.staff() && (self.quotas.max_live_jobs.is_some() || self.quotas.jobs_per_hour.is_some()))
            || self.store.options().quota_bytes_per_owner.is_some();
        let owner = req.owner.clone().unwrap_or_else(|| ANONYMOUS.into());
        let lock = self.admitting.lock().expect("admitting lock").entry(owner).or_default().clone();
        let _admitting = if binds { Some(lock.lock().await) } else { None };
        if !who.role.staff() {
            quota::check(
                &self.quotas,
                &self.store,
                req.owner.as_deref().unwrap_or(ANONYMOUS),
                self.live_of(req.owner.as_deref()),
            )
            .await?;
        }
        let derived: DerivedGainsDto = spec.gains.derive(&spec.design).into();
        // A run on a real arm stores its twin's prediction too.
        let ticks = if rig.kind().is_hardware() && !req.twin { 2 * spec.ticks() } else { spec.ticks() };
        let new = NewExperiment {
            rig: req.rig.clone(),
            owner: req.owner.clone().unwrap_or_else(|| ANONYMOUS.into()),
            pacing: req.pacing.as_str().into(),
            request: to_json(&req)?,
            derived: to_json(&derived)?,
            stability: to_json(&stab)?,
            ticks: spec.ticks(),
            note,
            audit,
        };
        // Room on disk for the whole record, its video too, promised before the row exists.
        let video = match (req.pacing, rig.camera()) {
            (RunMode::Realtime, Some(_)) => video_bytes(self.camera_record(), spec.duration_s),
            _ => 0,
        };
        // A run is never refused for its video: without room for it, it is kept without.
        let video = match self.check_quota(&new.owner, ticks, video).await {
            Ok(()) => video,
            Err(_) if video > 0 => {
                self.check_quota(&new.owner, ticks, 0).await?;
                0
            }
            Err(e) => return Err(e),
        };
        let (ticket, video) = match self.store.admit_with(ticks, video) {
            Ok(t) => (t, video),
            Err(_) if video > 0 => (self.store.admit(ticks)?, 0),
            Err(e) => return Err(e.into()),
        };
        let id = self.store.insert(new).await?;
        self.register_audience(id, &req);
        let queue_position = self.enqueue(id, &req, spec, ticket, lease.map(|l| l.0));
        if let Some(h) = self.handle(id) {
            h.video_bytes.store(video, Ordering::Release);
            h.admission_ns.store(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        }
        let lease_epoch = lease.map(|l| l.1);
        let mut e = EventFrame::new(&req.rig, "queued", Some(id));
        e.status = Some("queued".into());
        e.detail = serde_json::json!({"queue_position": queue_position, "eta_s": self.eta(id), "pacing": req.pacing,
            "lease_epoch": lease_epoch});
        self.bus.event(e);
        Ok(Admitted { id, queue_position, stability: stab, derived, lease_epoch })
    }

    /// Jobs of `owner` queued or running now.
    fn live_of(&self, owner: Option<&str>) -> u64 {
        let owner = owner.unwrap_or(ANONYMOUS);
        self.live.lock().expect("live lock").values().filter(|h| h.owner == owner).count() as u64
    }

    /// Tells the live streams who may see experiment `id` (its owner, those it is shared
    /// with, staff).
    pub(super) fn register_audience(&self, id: ExperimentId, req: &ExperimentRequest) {
        self.bus.register(id, req.owner.as_deref().unwrap_or(ANONYMOUS));
    }

    /// Refuses a record that would take its owner past `storage.quota_mb_per_owner`.
    async fn check_quota(&self, owner: &str, ticks: u64, video: u64) -> JobResult<()> {
        let Some(quota) = self.store.options().quota_bytes_per_owner else { return Ok(()) };
        // The live jobs first, then the stored records: a job ends by committing its record,
        // then leaving the live set, so one that ends between the two reads is counted at
        // least once. The other order missed it (read neither stored yet nor live any more):
        // a fifth record fitted a quota of four (2026-12-23, once a record's end no longer
        // read its samples back and jobs ended sooner).
        let pending: u64 = {
            let live = self.live.lock().expect("live lock");
            live.values().filter(|h| h.owner == owner).map(|h| h.ticket.bytes()).sum()
        };
        let stored = self.store.owner_bytes(owner).await?;
        let needed = record_bytes(ticks) + video;
        if stored + pending + needed > quota {
            return Err(
                crate::store::StoreError::Quota { owner: owner.into(), used: stored + pending, needed, quota }.into()
            );
        }
        Ok(())
    }
}

/// The request's rt-core spec, built and validated once, and the rules of its run mode on
/// this rig.
fn checked_spec(req: &ExperimentRequest, rig: &Rig) -> JobResult<ExperimentSpec> {
    if let Some(o) = &req.owner {
        if o.is_empty() || o.chars().count() > 64 || o.chars().any(char::is_control) {
            return Err(JobError::invalid("owner", "must be 1-64 printable characters"));
        }
    }
    let spec = req.spec();
    spec.validate()?;
    if req.twin && !rig.kind().is_hardware() {
        return Err(JobError::invalid(
            "twin",
            format!("rig {:?} is simulated: it has no twin (submit without \"twin\")", rig.id()),
        ));
    }
    if req.twin && req.pacing == RunMode::Realtime {
        return Err(JobError::invalid(
            "pacing",
            format!("a twin run simulates rig {:?} unpaced: pacing must be \"batch\" (the default)", rig.id()),
        ));
    }
    if rig.kind().is_hardware() && req.pacing == RunMode::Batch && !req.twin {
        return Err(JobError::invalid(
            "pacing",
            format!(
                "rig {:?} is a real arm: only \"realtime\" experiments run on it (run batch simulations on a \
                 sim rig, or on this rig's digital twin with \"twin\": true)",
                rig.id()
            ),
        ));
    }
    Ok(spec)
}

/// Realtime runs use the arm as mounted, exactly like the real rig.
fn mounted_payload_matches(rig: &Rig, spec: &ExperimentSpec) -> JobResult<()> {
    let mounted = rig.mounted_payload();
    if mounted == spec.payload {
        return Ok(());
    }
    Err(JobError::Conflict(format!(
        "rig {:?} has {} kg ({} kg m^2) mounted; a realtime experiment must use the mounted payload \
         (change it with PUT /api/v1/rigs/{}/payload, or run it as a batch job)",
        rig.id(),
        mounted.mass_kg,
        mounted.inertia_kgm2,
        rig.id()
    )))
}

/// The stability gate (Eq. 23 and the closed-loop sweep over the payload range), off the
/// runtime; an unstable design runs only on a simulated arm and only when asked for.
async fn stability_gate(
    req: &ExperimentRequest,
    rig: &Rig,
    spec: &ExperimentSpec,
    cache: &super::caches::StabilityCache,
) -> JobResult<StabilityDto> {
    let range = [0.0, rt_core::params::MAX_PAYLOAD_KG];
    let points = crate::dto::defaults::stability_points();
    let key = super::caches::StabilityCache::key(spec, range, points);
    let stab = match cache.get(&key) {
        Some(s) => s,
        None => {
            let spec = spec.clone();
            let s = tokio::task::spawn_blocking(move || stability(&spec, range, points))
                .await
                .map_err(|e| JobError::Internal(e.to_string()))??;
            cache.put(key, s.clone());
            s
        }
    };
    if let Some(why) = refusal(spec, &stab) {
        if !(req.allow_unstable && (rig.kind() == RigKind::Sim || req.twin)) {
            return Err(JobError::invalid(
                "gains",
                format!("unstable design refused: {why}. Set allow_unstable: true to run it on a simulated rig anyway"),
            ));
        }
    }
    Ok(stab)
}

fn stale(rig: &str, sent: u64, now: u64) -> String {
    format!(
        "Lease-Epoch {sent} is stale: the lease of rig {rig:?} is at epoch {now} (it changed hands since); reload the \
         rig's state (GET /api/v1/rigs) and try again"
    )
}

fn to_json<T: serde::Serialize>(v: &T) -> JobResult<String> {
    serde_json::to_string(v).map_err(|e| JobError::Internal(format!("encoding a record: {e}")))
}

/// What a realtime run's video may take: its budget, or less for a short run (a frame of
/// 640x480 JPEG is ~25 KB; 64 KB are counted).
fn video_bytes(p: crate::config::camera::RecordPolicy, duration_s: f64) -> u64 {
    let frames = (duration_s.max(0.0) * f64::from(p.fps)).ceil() as u64 + 1;
    p.budget_bytes.min(frames.saturating_mul(64 * 1024))
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;
    use crate::testing::gateway;

    fn req(v: serde_json::Value) -> ExperimentRequest {
        serde_json::from_value(v).expect("a request")
    }

    fn staff() -> Principal {
        Principal {
            user_id: 1,
            name: "admin".into(),
            role: crate::auth::Role::Admin,
            scopes: crate::auth::Scopes::all(),
            by_cookie: false,
            from: None,
        }
    }

    fn field_of(e: &JobError) -> &str {
        match e {
            JobError::Invalid { field, .. } => field,
            _ => "",
        }
    }

    /// Each refusal of admission names its field or its reason, and leaves no record; an
    /// admitted request says where it queued and under which lease.
    #[tokio::test(flavor = "multi_thread")]
    async fn admission_refuses_by_field_and_admits_with_its_lease() {
        let gw = gateway("admission").await;
        let jobs = &gw.state.jobs;
        let refused = [
            (json!({"rig": "arm9"}), "rig"),
            (json!({"rig": "sim", "owner": ""}), "owner"),
            (json!({"rig": "sim", "duration_s": 0.0}), "duration_s"),
            (json!({"rig": "sim", "twin": true}), "twin"),
            (json!({"rig": "sim", "gains": {"kp": 9000, "kv": 200}}), "gains"),
        ];
        for (body, field) in refused {
            let e = jobs.submit(req(body.clone()), &staff(), None).await.expect_err("refused");
            assert_eq!(field_of(&e), field, "{body}: {e}");
        }
        // A realtime run must use the payload the rig carries; a stale lease epoch is refused.
        let heavy = json!({"rig": "sim", "pacing": "realtime", "payload": {"mass_kg": 0.3}});
        assert!(
            matches!(jobs.submit(req(heavy), &staff(), None).await, Err(JobError::Conflict(m)) if m.contains("mounted"))
        );
        let rt = json!({"rig": "sim", "pacing": "realtime", "duration_s": 0.01});
        assert!(
            matches!(jobs.submit(req(rt.clone()), &staff(), Some(999)).await, Err(JobError::Conflict(m)) if m.contains("stale"))
        );
        let all = crate::store::ListFilter { limit: 100, ..Default::default() };
        assert_eq!(jobs.store().list(&all).await.expect("list").len(), 0, "a refusal left a record");

        // Unstable on a simulated rig when asked for; batch runs hold no lease, realtime ones do.
        let unstable =
            json!({"rig": "sim", "gains": {"kp": 9000, "kv": 200}, "allow_unstable": true, "duration_s": 0.01});
        let a = jobs.submit(req(unstable), &staff(), None).await.expect("admitted");
        assert!(!a.stability.closed_loop.stable);
        assert_eq!(a.lease_epoch, None);
        let b = jobs.submit(req(rt), &staff(), None).await.expect("admitted");
        assert!(b.id > a.id);
        assert_eq!(b.lease_epoch, Some(jobs.leases().get("sim").epoch));
        assert!(b.derived.from_eq14);
        assert_eq!(jobs.store().list(&all).await.expect("list").len(), 2);
    }
}
