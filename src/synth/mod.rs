//! Synthetic captures with known truth: a physically motivated renderer of a plate with a
//! through hole as the sensor sees it, and writers of gauge datasets.

pub mod rng;
