//! Building a Burn module with reproducible weights. Burn's initialiser RNG is global, so
//! seeding and drawing happen under one process-wide lock.

use std::sync::Mutex;

use burn::module::Module;
use burn::tensor::Device;

static INIT_LOCK: Mutex<()> = Mutex::new(());

/// Builds a module with weights drawn from `seed` (Burn's initialiser RNG is global, so the
/// seeding and the drawing happen under one lock).
pub fn seeded_init<M: Module>(device: &Device, seed: u64, init: impl FnOnce(&Device) -> M) -> M {
    locked_init(device, |d| {
        d.seed(seed);
        init(d)
    })
}

/// Builds a module without seeding, under the same lock, with its parameters drawn at once.
/// Burn initialises parameters lazily from its global generator, so any model built another
/// way (a template about to receive loaded weights, a test's network) could draw numbers in
/// the middle of a [`seeded_init`] elsewhere in the process and change that model.
pub fn locked_init<M: Module>(device: &Device, init: impl FnOnce(&Device) -> M) -> M {
    let _guard = INIT_LOCK
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let module = init(device).materialize();
    // `materialize` leaves lazy parameters undrawn; clones share their initialisation, so
    // recording a clone makes every parameter of `module` draw its values now.
    drop(module.clone().into_record());
    module
}
