//! Small numeric helpers at the bottom of the crate: order statistics, the root mean
//! square, a seeded random number generator ([`rng`]) and a dense Levenberg-Marquardt
//! solver ([`lm`]).
//!
//! **Invariant:** this module depends on nothing else in the crate, so that every layer
//! (vision, geometry, measure, synth, replay) may use it without a cycle.

pub mod lm;
pub mod rng;

/// Median of a slice (reorders it): the element of rank `len / 2`, so the upper of the two
/// middle values for an even length; 0 for an empty slice.
pub fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// Whether [`median`] of `values` would be at least `bound`, by counting instead of
/// selecting: the median, the element of rank n / 2, is at least `bound` exactly when no more
/// than n / 2 values are below it (a least-median search rejects most candidates so). For a
/// non-empty slice without negative NaNs (residuals, distances); an empty one answers true.
pub fn median_at_least(values: &[f64], bound: f64) -> bool {
    values.iter().filter(|v| **v < bound).count() <= values.len() / 2
}

/// An angle in degrees within [0, 360): `angle_rad.to_degrees().rem_euclid(360.0)`, bit for bit,
/// without its `fmod` for the angles within one turn either way (those of `atan2`, which every
/// rim point takes).
#[inline]
pub fn degrees_in_turn(angle_rad: f64) -> f64 {
    let d = angle_rad.to_degrees();
    // -360 itself is left to `rem_euclid`, which gives -0 for it.
    if d > -360.0 && d < 0.0 {
        d + 360.0
    } else if (0.0..360.0).contains(&d) {
        d
    } else {
        d.rem_euclid(360.0)
    }
}

/// [`median`] of owned values (for a median of values collected on the spot).
pub fn median_of(mut values: Vec<f64>) -> f64 {
    median(&mut values)
}

/// Root mean square, `sqrt(sum x² / n)`, in the unit of the values; NaN for no values.
pub fn rms(values: impl IntoIterator<Item = f64>) -> f64 {
    let (sum_sq, n) = values.into_iter().fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    (sum_sq / n as f64).sqrt()
}

/// Sample standard deviation (n - 1), in the unit of the values; `None` below two values.
pub fn sample_sd(values: &[f64]) -> Option<f64> {
    if values.len() < 2 {
        return None;
    }
    let n = values.len() as f64;
    let m = values.iter().sum::<f64>() / n;
    Some((values.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

/// Arithmetic mean, in the unit of the values; NaN for no values.
pub fn mean(values: impl IntoIterator<Item = f64>) -> f64 {
    let (sum, n) = values.into_iter().fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    sum / n as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn degrees_in_turn_is_rem_euclid_of_the_degrees_bit_for_bit() {
        let mut rng = rng::SplitMix64::new(7);
        let (pi, tau) = (std::f64::consts::PI, std::f64::consts::TAU);
        let specials = [0.0, -0.0, pi, -pi, tau, -tau, 1e-300, -1e-300, 7.0, -7.0, 1e3, -1e3, f64::INFINITY];
        let random = (0..100_000).map(|_| (rng.uniform() - 0.5) * 2.0 * std::f64::consts::PI);
        for a in specials.into_iter().chain(random) {
            let expected = a.to_degrees().rem_euclid(360.0);
            assert_eq!(degrees_in_turn(a).to_bits(), expected.to_bits(), "{a}");
        }
    }

    #[test]
    fn median_takes_the_upper_middle_and_is_zero_when_empty() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 3.0);
        assert_eq!(median(&mut []), 0.0);
        assert_eq!(median_of(vec![-1.0, f64::INFINITY, 5.0]), 5.0);
    }

    #[test]
    fn rms_and_mean_of_hand_computed_values() {
        assert_eq!(rms([3.0, 4.0, 0.0, 0.0]), 2.5);
        assert_eq!(mean([1.0, 2.0, 6.0]), 3.0);
        assert!(rms(std::iter::empty()).is_nan() && mean(Vec::new()).is_nan());
    }
}
