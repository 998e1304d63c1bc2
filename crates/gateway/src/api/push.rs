//! The one signed-push path, shared by `POST /api/v1/nodes/{id}/params` and the calibration
//! service's push step: check the request, allocate the version, refuse by content what the
//! target node would refuse (`crate::accept`), sign, store the set and its pending push, and
//! hand it to the runtime. Nothing is signed or stored when any check fails. A rollback
//! ([`Pusher::rollback`]) takes the values of a set signed earlier and goes the same path.
//! Every push is recorded with who made it ([`PushOrigin`]).

use std::sync::{Arc, Mutex};

use axum::http::StatusCode;
use borelink_api::{PushAccepted, PushRequest, RollbackRequest, PARAM_FILE_FORMAT};
use borelink_keys::SigningKey;
use borelink_proto::{NodeId, ParamBody, RejectReason, MAX_SENSORS_PER_NODE};
use tokio::sync::mpsc;

use super::{blocking_read, ApiError, PushCommand};
use crate::accept::Refused;
use crate::store::{unix_ms, PushOrigin, StoreError, StoreHandle, StoreReader};

/// Why a push was not started.
#[derive(Debug)]
pub enum PushFailure {
    /// The request cannot be pushed as asked (bad values, unknown node, version conflict,
    /// shutting down...).
    Api(ApiError),
    /// The target node would refuse it by content; nothing was signed.
    Refused(Refused),
}

impl From<ApiError> for PushFailure {
    fn from(e: ApiError) -> Self {
        PushFailure::Api(e)
    }
}

impl PushFailure {
    /// What went wrong, for people.
    pub fn message(&self) -> &str {
        match self {
            PushFailure::Api(e) => e.message(),
            PushFailure::Refused(r) => &r.message,
        }
    }
}

/// Signs and starts pushes (see the module doc). One per gateway, shared.
pub struct Pusher {
    reader: Arc<Mutex<StoreReader>>,
    store: StoreHandle,
    key: SigningKey,
    pushes: mpsc::Sender<PushCommand>,
    /// Serialises version assignment so two concurrent pushes cannot pick the same version.
    lock: tokio::sync::Mutex<()>,
}

/// Narrows to f32 (the wire type) and checks every value stays finite.
fn finite_f32(name: &str, v: f64) -> Result<f32, ApiError> {
    let x = v as f32;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(ApiError::bad_request(format!(
            "{name} is not a finite 32-bit value: {v}"
        )))
    }
}

fn mat(name: &str, m: &[[f64; 3]; 3]) -> Result<[[f32; 3]; 3], ApiError> {
    let mut out = [[0f32; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = finite_f32(&format!("{name}[{i}][{j}]"), m[i][j])?;
        }
    }
    Ok(out)
}

fn vec3(name: &str, v: &[f64; 3]) -> Result<[f32; 3], ApiError> {
    let mut out = [0f32; 3];
    for i in 0..3 {
        out[i] = finite_f32(&format!("{name}[{i}]"), v[i])?;
    }
    Ok(out)
}

/// The version of the next set for (target, sensor, triad): the highest known + 1, within
/// [`borelink_params::MAX_VERSION`]. An explicit `requested` version must equal it.
pub(super) fn next_version(
    target: NodeId,
    sensor: u8,
    triad: &str,
    max_known: u64,
    requested: Option<u64>,
) -> Result<u64, PushFailure> {
    let next = max_known
        .checked_add(1)
        .filter(|&n| borelink_params::check_version(n).is_ok());
    let Some(next) = next else {
        return Err(ApiError::refused(
            RejectReason::VersionOutOfRange,
            format!(
                "version space exhausted for node {target} sensor {sensor} {triad}: the highest known version {max_known} is the largest accepted ({})",
                borelink_params::MAX_VERSION
            ),
        )
        .into());
    };
    match requested {
        Some(v) if v != next => Err(ApiError::new(
            StatusCode::CONFLICT,
            format!(
                "version {v} is not the next version for node {target} sensor {sensor} {triad}: expected {next} (the highest known is {max_known}); omit \"version\" to get it assigned"
            ),
        )
        .into()),
        _ => Ok(next),
    }
}

impl Pusher {
    pub(super) fn new(
        reader: Arc<Mutex<StoreReader>>,
        store: StoreHandle,
        key: SigningKey,
        pushes: mpsc::Sender<PushCommand>,
    ) -> Pusher {
        Pusher {
            reader,
            store,
            key,
            pushes,
            lock: tokio::sync::Mutex::new(()),
        }
    }

    /// Re-signs the set this gateway signed as `req.to_version` for (`target`, sensor,
    /// triad) as the next version and pushes it like [`Pusher::push`] (same checks against
    /// the node's limits), recorded as made by `by` and a rollback of that version. A version
    /// it never signed for that very (node, sensor, triad) is a 404.
    pub async fn rollback(
        &self,
        target: NodeId,
        req: &RollbackRequest,
        by: String,
    ) -> Result<PushAccepted, PushFailure> {
        let triad = super::parse_triad(&req.triad)?;
        let (sensor, to) = (req.sensor, req.to_version);
        let stored = blocking_read(&self.reader, move |r| {
            r.signed_set(target, sensor, triad, to)
        })
        .await?;
        let set = match stored {
            None => {
                return Err(ApiError::not_found(format!(
                    "node {target} sensor {sensor} {triad} has no version {to} signed by this gateway"
                ))
                .into())
            }
            Some(Err(damaged)) => {
                return Err(ApiError::internal(format!(
                    "the stored version {to} of node {target} sensor {sensor} {triad} cannot be read: {damaged}"
                ))
                .into())
            }
            Some(Ok(set)) => set,
        };
        let b = &set.body;
        let m64 = |m: &[[f32; 3]; 3]| m.map(|row| row.map(f64::from));
        let push = PushRequest {
            m_per_c: m64(&b.m_per_c),
            b_per_c: b.b_per_c.map(f64::from),
            ref_temp_c: f64::from(b.ref_temp_c),
            ..PushRequest::new(sensor, triad, m64(&b.m), b.b.map(f64::from))
        };
        let origin = PushOrigin {
            pushed_by: by,
            rollback_of: Some(to),
        };
        self.push(target, &push, origin).await
    }

    /// Checks, versions, signs, stores and starts the push of `req` to `target`, recorded as
    /// made by `origin`.
    pub async fn push(
        &self,
        target: NodeId,
        req: &PushRequest,
        origin: PushOrigin,
    ) -> Result<PushAccepted, PushFailure> {
        if let Some(f) = req.format.as_deref().filter(|f| *f != PARAM_FILE_FORMAT) {
            return Err(ApiError::bad_request(format!(
                "unsupported format {f:?} (expected {PARAM_FILE_FORMAT:?})"
            ))
            .into());
        }
        let triad = super::parse_triad(&req.triad)?;
        if usize::from(req.sensor) >= MAX_SENSORS_PER_NODE {
            return Err(ApiError::bad_request(format!(
                "bad sensor {}: a node has at most {MAX_SENSORS_PER_NODE} sensors (0..={})",
                req.sensor,
                MAX_SENSORS_PER_NODE - 1
            ))
            .into());
        }
        let m = mat("m", &req.m)?;
        let b = vec3("b", &req.b)?;
        let m_per_c = mat("m_per_c", &req.m_per_c)?;
        let b_per_c = vec3("b_per_c", &req.b_per_c)?;
        let ref_temp_c = finite_f32("ref_temp_c", req.ref_temp_c)?;

        let _guard = self.lock.lock().await;
        let sensor = req.sensor;
        let triad_name = triad.as_str();
        let now = unix_ms();
        let (node, sensors, max_known) = blocking_read(&self.reader, move |r| {
            Ok((
                r.node(target, now)?,
                r.reported_sensors(target)?,
                r.max_param_version(target, sensor, triad_name)?,
            ))
        })
        .await?;
        if node.is_none() {
            return Err(ApiError::not_found(format!(
                "unknown node {target}: never heard by this gateway"
            ))
            .into());
        }
        if let Some(list) = sensors {
            if !list.contains(&sensor) {
                return Err(ApiError::bad_request(format!(
                    "node {target} reports no sensor {sensor} (it has {list:?})"
                ))
                .into());
            }
        }
        let version = next_version(target, sensor, triad_name, max_known, req.version)?;
        let body = ParamBody {
            target,
            sensor,
            triad,
            version,
            m,
            b,
            m_per_c,
            b_per_c,
            ref_temp_c,
            key_id: [0; 8],
        };
        let checked = body.clone();
        if let Some(refused) =
            blocking_read(&self.reader, move |r| crate::accept::check(r, &checked)).await?
        {
            return Err(PushFailure::Refused(refused));
        }
        let set = borelink_keys::sign(&self.key, body);
        let push_id = self
            .store
            .new_push(set.clone(), origin.clone())
            .await
            .map_err(|e| match e {
                StoreError::VersionExists { .. } => {
                    ApiError::new(StatusCode::CONFLICT, e.to_string())
                }
                other => ApiError::internal(other.to_string()),
            })?;
        if self
            .pushes
            .send(PushCommand { push_id, set })
            .await
            .is_err()
        {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "the gateway is shutting down",
            )
            .into());
        }
        tracing::info!(
            push_id,
            node = target,
            sensor,
            triad = triad_name,
            version,
            pushed_by = %origin.pushed_by,
            rollback_of = origin.rollback_of,
            "parameter push started"
        );
        Ok(PushAccepted {
            push_id,
            node: target,
            sensor,
            triad,
            version,
            key_id: borelink_keys::hex(&borelink_keys::key_id(&self.key.verifying_key())),
            state: "pending".into(),
            pushed_by: Some(origin.pushed_by),
            rollback_of: origin.rollback_of,
        })
    }
}
