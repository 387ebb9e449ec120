//! `Shared<T>`: the interior mutability of the tensor graph (a node's state, a tape entry's saved
//! tensors, a leaf's gradient), safe across threads so that tensors, models and predictors are
//! `Send + Sync`.
//!
//! It reads like `RefCell` (`borrow`, `borrow_mut`) over an `RwLock`: several readers at once, one
//! writer alone. A panic while a guard is held does not poison the value for later users: every
//! write here replaces a whole value, so what a panicking writer leaves is still well formed.

use std::sync::{PoisonError, RwLock, RwLockReadGuard, RwLockWriteGuard};

pub(crate) struct Shared<T>(RwLock<T>);

impl<T> Shared<T> {
    pub const fn new(value: T) -> Shared<T> {
        Shared(RwLock::new(value))
    }

    pub fn borrow(&self) -> RwLockReadGuard<'_, T> {
        self.0.read().unwrap_or_else(PoisonError::into_inner)
    }

    pub fn borrow_mut(&self) -> RwLockWriteGuard<'_, T> {
        self.0.write().unwrap_or_else(PoisonError::into_inner)
    }
}
