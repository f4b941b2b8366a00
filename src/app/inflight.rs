//! Requests in flight by key: a duplicate that arrives while the first is being measured
//! waits for it (and then answers the stored original). The entry of a key lives exactly as
//! long as someone holds or waits for it, whichever way they leave (a timeout included).

use crate::store::RequestKey;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};

type KeyLock = Arc<tokio::sync::Mutex<()>>;

/// The keys in flight, with the number of requests holding or waiting for each.
#[derive(Default)]
pub(super) struct Inflight {
    keys: Mutex<HashMap<RequestKey, (KeyLock, usize)>>,
}

/// Holds a key; dropping it lets the next request with the key go.
pub(super) struct KeyGuard<'a> {
    set: &'a Inflight,
    key: RequestKey,
    held: Option<tokio::sync::OwnedMutexGuard<()>>,
}

impl Inflight {
    /// Waits until no other request holds `key`, then holds it.
    pub(super) async fn enter(&self, key: RequestKey) -> KeyGuard<'_> {
        let lock = {
            let mut keys = self.keys.lock().unwrap_or_else(PoisonError::into_inner);
            let entry = keys.entry(key.clone()).or_insert_with(|| (KeyLock::default(), 0));
            entry.1 += 1;
            Arc::clone(&entry.0)
        };
        // The guard exists before the wait: a request cancelled while waiting still leaves.
        let mut guard = KeyGuard { set: self, key, held: None };
        guard.held = Some(lock.lock_owned().await);
        guard
    }

    /// Keys held or waited for.
    pub(super) fn len(&self) -> usize {
        self.keys.lock().unwrap_or_else(PoisonError::into_inner).len()
    }
}

impl Drop for KeyGuard<'_> {
    fn drop(&mut self) {
        self.held.take();
        let mut keys = self.set.keys.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(entry) = keys.get_mut(&self.key) {
            entry.1 -= 1;
            if entry.1 == 0 {
                keys.remove(&self.key);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn key(id: &str) -> RequestKey {
        RequestKey { cell: "c".into(), request_id: id.into() }
    }

    #[tokio::test]
    async fn a_duplicate_waits_and_nothing_leaks_when_a_waiter_gives_up() {
        let set = Inflight::default();
        let first = set.enter(key("a")).await;
        // A second request with the same key waits; one with another key does not.
        let waited = tokio::time::timeout(Duration::from_millis(50), set.enter(key("a"))).await;
        assert!(waited.is_err(), "the duplicate waits for the first");
        let other = tokio::time::timeout(Duration::from_millis(50), set.enter(key("b"))).await;
        assert!(other.is_ok());
        drop(other);
        assert_eq!(set.len(), 1, "the timed-out waiter left no trace");
        drop(first);
        assert_eq!(set.len(), 0);
        let again = tokio::time::timeout(Duration::from_millis(50), set.enter(key("a"))).await;
        assert!(again.is_ok(), "free again");
    }
}
