//! MuJoCo plumbing: the embedded model XML, one compiled model per id shared
//! by every environment of that id, and MuJoCo's log routed to `tracing`.
//!
//! The XML is Gymnasium 1.4.0's (`gymnasium/envs/mujoco/assets/`), copied out
//! of the wheel by `scripts/setup-mujoco.sh` and compiled into the binary, so
//! `lvrep` needs no asset files at run time. Walker2d-v5 loads
//! `walker2d_v5.xml`, as Gymnasium's `walker2d_v5.py` does.

use std::cell::Cell;
use std::sync::{Arc, Mutex, Once};

use mujoco_rs::prelude::{MjModel, MjtLogLevel};
use mujoco_rs::wrappers::mj_logging::MjLogMessage;

use super::{EnvError, EnvId};

/// Gymnasium's model XML for `id`.
pub(super) fn model_xml(id: EnvId) -> &'static str {
    match id {
        EnvId::HalfCheetahV5 => include_str!(concat!(env!("LVREP_GYM_ASSETS"), "/half_cheetah.xml")),
        EnvId::HopperV5 => include_str!(concat!(env!("LVREP_GYM_ASSETS"), "/hopper.xml")),
        EnvId::Walker2dV5 => include_str!(concat!(env!("LVREP_GYM_ASSETS"), "/walker2d_v5.xml")),
        EnvId::AntV5 => include_str!(concat!(env!("LVREP_GYM_ASSETS"), "/ant.xml")),
    }
}

/// Compiled models, one per id, built on first use.
static MODELS: Mutex<[Option<Arc<MjModel>>; 4]> = Mutex::new([None, None, None, None]);

/// The compiled model of `id`, shared: compiled once per process, then the
/// same `Arc` for every caller. `MjModel` is read-only during simulation, so
/// any number of threads step their own `MjData` over it.
pub fn shared_model(id: EnvId) -> Result<Arc<MjModel>, EnvError> {
    install_log_handler();
    // A poisoned lock only means another thread panicked while loading; the
    // table itself is always in a valid state.
    let mut models = MODELS.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(model) = &models[id.index()] {
        return Ok(Arc::clone(model));
    }
    COMPILING.set(true);
    let compiled = MjModel::from_xml_string(model_xml(id));
    COMPILING.set(false);
    let model = Arc::new(compiled.map_err(|source| EnvError::Model { env: id, source })?);
    models[id.index()] = Some(Arc::clone(&model));
    Ok(model)
}

static LOG_HANDLER: Once = Once::new();

thread_local! {
    /// True while this thread compiles an embedded model: the XML is fixed,
    /// so its compiler warnings (Ant's deprecated `settotalmass`) are known
    /// and not the user's to act on; they go to the debug level.
    static COMPILING: Cell<bool> = const { Cell::new(false) };
}

/// Sends MuJoCo's messages to `tracing` instead of its default handler,
/// which prints to stdout and appends to `MUJOCO_LOG.TXT` in the working
/// directory (Ant's XML alone triggers a deprecation warning on every load).
fn install_log_handler() {
    LOG_HANDLER.call_once(|| {
        // SAFETY: mujoco-rs requires that no other thread uses MuJoCo during
        // this call. Every MuJoCo object in lvrep descends from a model that
        // `shared_model` returns, and this runs before the first one is
        // compiled; a second caller blocks in `call_once` until it is done.
        unsafe { mujoco_rs::logging::set_log_handler(forward_to_tracing) }
    });
}

/// MuJoCo calls this across the FFI boundary, so it must not panic: text is
/// taken as MuJoCo formats it (ASCII).
fn forward_to_tracing(message: &MjLogMessage) {
    let subject = message.subject();
    let body = message.body().unwrap_or_default();
    match message.level() {
        MjtLogLevel::mjLOG_ERROR => tracing::error!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_WARNING if !COMPILING.get() => tracing::warn!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_WARNING | MjtLogLevel::mjLOG_INFO => tracing::debug!(target: "mujoco", "{subject} {body}"),
        _ => tracing::trace!(target: "mujoco", "{subject} {body}"),
    }
}
