//! The finish of a real sheet-metal top face, for the plate renderer: laser speckle, a
//! mottled coating, scratches, oil droplets with glints and a dark oil film.
//!
//! Everything is a function of the point on the plate (plate frame, mm) and a seed, so that
//! the stratified samples of a pixel integrate it like a camera pixel does:
//! - **Speckle** (laser image only: the LED light is incoherent). Fully developed speckle is
//!   the intensity of a circular complex Gaussian field: here the rough surface's field (white
//!   complex noise on a lattice of spacing `σ`, each component the sum of two uniforms, times
//!   the square root of the sheet's profile) seen through a lens whose amplitude response is a
//!   Gaussian of width `σ`. Its intensity's autocorrelation is `exp(-d² / 2σ²)`, whose full
//!   width at half maximum, the *grain*, is `2.355 σ`; on a uniformly lit face it is
//!   exponentially distributed with mean 1 before the pixel integrates it. Each laser has its
//!   own field (another wavelength and angle). The grain is fixed in surface millimetres (a
//!   lens's speckle would scale with the magnification and stretch with the tilt), and the
//!   renderer's defocus blur comes on top. The inner wall reads the same field over its
//!   unrolled surface (arc length about the plate's z axis, depth), so it is not independent
//!   of the face's.
//! - **Mottle**: the coating's albedo varies by up to `±mottle` over patches of
//!   `mottle_patch_mm` (two octaves of smooth value noise).
//! - **Scratches**: straight grooves of a given width whose albedo is a factor of the face's.
//! - **Droplets**: thin spherical caps of oil; the face under them reads slightly darker, and
//!   their curved surface reflects the LEDs and the lasers in a sharp Phong lobe (glints that
//!   clip).
//! - **Oil film**: a dark film over a sector of the measured hole's surroundings, from its rim
//!   out to an irregular edge, that hides the rim there.

use crate::numeric::rng::SplitMix64;
use nalgebra::Vector3;

/// A scratch on the top face, plate frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scratch {
    /// One end, mm.
    pub from_mm: [f64; 2],
    /// The other end, mm.
    pub to_mm: [f64; 2],
    /// Width across, mm.
    pub width_mm: f64,
    /// The albedo inside it, as a factor of the face's.
    pub albedo_factor: f64,
}

/// An oil droplet on the top face, plate frame: a spherical cap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Droplet {
    /// Centre, mm.
    pub center_mm: [f64; 2],
    /// Radius of its contact disc, mm.
    pub radius_mm: f64,
    /// Height of the cap, mm.
    pub height_mm: f64,
}

/// A dark oil film around the measured hole (the plate origin).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OilFilm {
    /// Where the sector starts, degrees from the plate's x axis.
    pub from_deg: f64,
    /// The sector's angle, degrees.
    pub span_deg: f64,
    /// Mean radius of its outer edge from the hole's centre, mm (the edge waves by ±10 %).
    pub outer_radius_mm: f64,
    /// The albedo under it, as a factor of the face's.
    pub albedo_factor: f64,
}

/// The finish of the top face. [`SurfaceFinish::clean`] changes nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceFinish {
    /// Seed of the speckle and the mottle.
    pub seed: u64,
    /// Speckle grain (full width at half maximum of the intensity autocorrelation), mm; 0:
    /// no speckle.
    pub speckle_grain_mm: f64,
    /// Largest relative deviation of the coating's albedo; 0: none.
    pub mottle: f64,
    /// Size of the mottle's patches, mm.
    pub mottle_patch_mm: f64,
    /// Scratches.
    pub scratches: Vec<Scratch>,
    /// Oil droplets.
    pub droplets: Vec<Droplet>,
    /// Strength of a droplet's glint, in LED levels (the image's LED level of a frontal
    /// plate) and in laser peaks.
    pub droplet_glint: f64,
    /// Phong exponent of a droplet's glint.
    pub droplet_shininess: f64,
    /// A dark oil film around the measured hole.
    pub film: Option<OilFilm>,
}

/// What a sample of the top face carries, for the renderer's test of where to area-sample:
/// bits of [`SurfaceFinish::tone`].
pub const IN_SCRATCH: u8 = 1 << 2;
/// ... on a droplet (its glints are sharp: every pixel of a droplet is area-sampled).
pub const ON_DROPLET: u8 = 1 << 3;
/// ... under the oil film.
pub const UNDER_FILM: u8 = 1 << 4;

impl SurfaceFinish {
    /// No finish: the clean plastic of the samples.
    pub fn clean() -> Self {
        Self {
            seed: 0,
            speckle_grain_mm: 0.0,
            mottle: 0.0,
            mottle_patch_mm: 0.5,
            scratches: Vec::new(),
            droplets: Vec::new(),
            droplet_glint: 0.0,
            droplet_shininess: 1.0,
            film: None,
        }
    }

    /// A seeded sheet-metal finish around a hole of `diameter_mm` at the plate origin: speckle of
    /// a 20 µm grain, a ±8 % mottle over 0.6 mm patches, four scratches 20-60 µm wide (two
    /// across the rim, two beside it), seven droplets 0.1-0.3 mm across, 0.3-4 mm outside the
    /// rim, with glints; no film.
    pub fn seeded(seed: u64, diameter_mm: f64) -> Self {
        let mut rng = SplitMix64::new(seed ^ 0x5eed_f1a1_u64);
        let r = diameter_mm / 2.0;
        let polar = |rho: f64, a_deg: f64| {
            let a = a_deg.to_radians();
            [rho * a.cos(), rho * a.sin()]
        };
        let mut scratches = Vec::new();
        for k in 0..4 {
            let a = rng.range(0.0, 360.0);
            let (from, to) = if k < 2 {
                // Across the rim: from inside the hole out onto the face, roughly radial.
                let skew = rng.range(-30.0, 30.0);
                let out = polar(r + rng.range(1.0, 3.0), a + skew * 0.2);
                (polar(r - 0.5, a), out)
            } else {
                // Beside the rim: a chord over 30°, 0.1-0.6 mm outside it all along (its middle
                // sags inwards by 1 - cos 15° = 3.4 % of its ends' radius).
                let rho = r / (15f64).to_radians().cos() + rng.range(0.1, 0.6);
                (polar(rho, a - 15.0), polar(rho + rng.range(0.0, 0.4), a + 15.0))
            };
            let albedo_factor = if rng.uniform() < 0.7 { rng.range(0.5, 0.75) } else { rng.range(1.25, 1.5) };
            scratches.push(Scratch { from_mm: from, to_mm: to, width_mm: rng.range(0.02, 0.06), albedo_factor });
        }
        let droplets = (0..7)
            .map(|_| {
                let radius_mm = rng.range(0.05, 0.15);
                let center_mm = polar(r + radius_mm + rng.range(0.3, 4.0), rng.range(0.0, 360.0));
                Droplet { center_mm, radius_mm, height_mm: radius_mm * rng.range(0.15, 0.3) }
            })
            .collect();
        Self {
            seed,
            speckle_grain_mm: 0.02,
            mottle: 0.08,
            mottle_patch_mm: 0.6,
            scratches,
            droplets,
            droplet_glint: 4.0,
            droplet_shininess: 400.0,
            film: None,
        }
    }

    /// The face's albedo here (plate frame, mm), as a factor of the plate's.
    pub fn albedo_factor(&self, x: f64, y: f64) -> f64 {
        let mut f = 1.0;
        if self.mottle > 0.0 {
            f *= 1.0 + self.mottle * self.mottle_noise(x, y);
        }
        for s in &self.scratches {
            if s.contains(x, y) {
                f *= s.albedo_factor;
            }
        }
        if self.droplet_at(x, y).is_some() {
            f *= 0.9;
        }
        if self.film.is_some_and(|film| film.covers(x, y)) {
            f *= self.film.map_or(1.0, |film| film.albedo_factor);
        }
        f
    }

    /// Which sharp features cover the point: a combination of [`IN_SCRATCH`], [`ON_DROPLET`]
    /// and [`UNDER_FILM`] (0 for none).
    pub fn tone(&self, x: f64, y: f64) -> u8 {
        let mut tone = 0;
        if self.scratches.iter().any(|s| s.contains(x, y)) {
            tone |= IN_SCRATCH;
        }
        if self.droplet_at(x, y).is_some() {
            tone |= ON_DROPLET;
        }
        if self.film.is_some_and(|film| film.covers(x, y)) {
            tone |= UNDER_FILM;
        }
        tone
    }

    /// The outward normal of a droplet's surface over the point, plate frame, if one is there.
    pub fn droplet_at(&self, x: f64, y: f64) -> Option<Vector3<f64>> {
        self.droplets.iter().find_map(|d| {
            let (dx, dy) = (x - d.center_mm[0], y - d.center_mm[1]);
            let rho2 = dx * dx + dy * dy;
            if rho2 >= d.radius_mm * d.radius_mm {
                return None;
            }
            // The cap's sphere: radius R = (a² + h²) / 2h, centre R - h below the face.
            let sphere = (d.radius_mm * d.radius_mm + d.height_mm * d.height_mm) / (2.0 * d.height_mm);
            Some(Vector3::new(dx, dy, (sphere * sphere - rho2).sqrt()) / sphere)
        })
    }

    /// The speckled intensity of laser `laser`'s sheet at surface coordinates (`s`, `t`), mm,
    /// as a factor of its peak: the sheet's profile `exp(-2 d² / w²)` (`d` the distance from the
    /// sheet's plane, `w` its 1/e² half-thickness) imaged through a lens whose amplitude
    /// response is the speckle kernel. The field is the sum over the lattice nodes of a random
    /// complex amplitude times the square root of the profile at the node times the kernel, so
    /// that its mean intensity is the profile blurred by the squared kernel and its speckle is
    /// the lens's (subjective speckle, as a camera sees it: the grain and the blur of the stripe
    /// come from one aperture). `d_mm` is the distance at (`s`, `t`) and `gradient` its
    /// derivative along `s` and `t`. Without speckle, the profile itself.
    pub fn speckled_profile(&self, laser: usize, (s, t): (f64, f64), d_mm: f64, gradient: [f64; 2], w_mm: f64) -> f64 {
        let profile = |d: f64| (-2.0 * d * d / (w_mm * w_mm)).exp();
        if self.speckle_grain_mm <= 0.0 {
            return profile(d_mm);
        }
        let sigma = self.speckle_grain_mm / (8.0 * std::f64::consts::LN_2).sqrt();
        // Lattice spacing = sigma: the sum of the squared kernel is then pi to 1e-4.
        let (gs, gt) = (s / sigma, t / sigma);
        let (cs, ct) = (gs.round() as i64, gt.round() as i64);
        const REACH: i64 = 3;
        let offsets = |c: i64, g: f64| -> [f64; 7] { std::array::from_fn(|k| (c + k as i64 - REACH) as f64 - g) };
        let (os, ot) = (offsets(cs, gs), offsets(ct, gt));
        let (ws, wt) = (os.map(|d| (-0.5 * d * d).exp()), ot.map(|d| (-0.5 * d * d).exp()));
        let key = self.seed ^ (laser as u64 + 1).wrapping_mul(0xD6E8_FEB8_6659_FD93);
        let (mut re, mut im) = (0.0, 0.0);
        for (j, wj) in wt.iter().enumerate() {
            for (i, wi) in ws.iter().enumerate() {
                let d = d_mm + sigma * (gradient[0] * os[i] + gradient[1] * ot[j]);
                let w = wi * wj * profile(d).sqrt();
                let h = lattice_hash(key, cs + i as i64 - REACH, ct + j as i64 - REACH);
                // Each component the sum of two uniforms (triangular, nearer a Gaussian than one).
                let q = |shift: u32| ((h >> shift) & 0xffff) as f64 / 65536.0;
                re += w * (q(0) + q(16) - 1.0);
                im += w * (q(32) + q(48) - 1.0);
            }
        }
        // E|g|² = 1/3 (each component's variance 1/6); the kernel's squares sum to pi.
        (re * re + im * im) / (std::f64::consts::PI / 3.0)
    }

    /// Smooth value noise in [-1, 1]: two octaves on lattices of the patch size and of 0.43 of it.
    fn mottle_noise(&self, x: f64, y: f64) -> f64 {
        let octave = |scale: f64, key: u64| {
            let (gx, gy) = (x / scale, y / scale);
            let (ix, iy) = (gx.floor(), gy.floor());
            let smooth = |f: f64| f * f * (3.0 - 2.0 * f);
            let (fx, fy) = (smooth(gx - ix), smooth(gy - iy));
            let node = |a: i64, b: i64| unit_of(lattice_hash(key, ix as i64 + a, iy as i64 + b) >> 40);
            let top = node(0, 0) * (1.0 - fx) + node(1, 0) * fx;
            let bottom = node(0, 1) * (1.0 - fx) + node(1, 1) * fx;
            top * (1.0 - fy) + bottom * fy
        };
        let key = self.seed ^ 0x6d6f_7474_6c65;
        (octave(self.mottle_patch_mm, key) + 0.5 * octave(0.43 * self.mottle_patch_mm, key ^ 1)) / 1.5
    }
}

impl Scratch {
    fn contains(&self, x: f64, y: f64) -> bool {
        let (ax, ay) = (self.to_mm[0] - self.from_mm[0], self.to_mm[1] - self.from_mm[1]);
        let (px, py) = (x - self.from_mm[0], y - self.from_mm[1]);
        let len2 = ax * ax + ay * ay;
        let t = if len2 > 0.0 { ((px * ax + py * ay) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let (dx, dy) = (px - t * ax, py - t * ay);
        dx * dx + dy * dy <= 0.25 * self.width_mm * self.width_mm
    }
}

impl OilFilm {
    fn covers(&self, x: f64, y: f64) -> bool {
        let a = y.atan2(x).to_degrees();
        let into = (a - self.from_deg).rem_euclid(360.0);
        if into > self.span_deg {
            return false;
        }
        let edge = self.outer_radius_mm * (1.0 + 0.1 * (3.0 * a.to_radians() + 0.7).sin());
        x * x + y * y <= edge * edge
    }
}

/// 64 mixed bits of a lattice node and a key: SplitMix64's finaliser applied to the key and
/// each coordinate in turn (one multiply-xor pass over `key ^ i * C1 ^ j * C2` leaves
/// correlations between nodes along lattice lines).
fn lattice_hash(key: u64, i: i64, j: i64) -> u64 {
    let mix = |z: u64| {
        let z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        let z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    mix(mix(mix(key) ^ i as u64) ^ j as u64)
}

/// 24 random bits as a uniform number in [-1, 1).
fn unit_of(bits: u64) -> f64 {
    (bits & 0xff_ffff) as f64 / f64::from(1u32 << 23) - 1.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speckle_is_fully_developed_with_its_grain() {
        let finish = SurfaceFinish { speckle_grain_mm: 0.03, seed: 3, ..SurfaceFinish::clean() };
        // A uniformly lit face: a sheet far thicker than the grain, at its centre.
        let flat = |laser: usize, s: f64, t: f64| finish.speckled_profile(laser, (s, t), 0.0, [0.0, 0.0], 1e6);
        // Point samples 1 mm apart (independent): mean 1, contrast 1 (exponential).
        let samples: Vec<f64> = (0..40_000).map(|k| flat(0, (k % 200) as f64, (k / 200) as f64)).collect();
        let mean = samples.iter().sum::<f64>() / samples.len() as f64;
        let sd = (samples.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / samples.len() as f64).sqrt();
        assert!((mean - 1.0).abs() < 0.03 && (sd / mean - 1.0).abs() < 0.05, "mean {mean}, contrast {}", sd / mean);
        // The autocorrelation at half the grain's width: exp(-d²/2σ²) = 0.5 at d = FWHM / 2... at
        // d = FWHM the covariance is 1/16 of the variance.
        let cov = |d: f64| {
            let pairs: Vec<(f64, f64)> = (0..40_000)
                .map(|k| {
                    let (s, t) = ((k % 200) as f64, (k / 200) as f64);
                    (flat(0, s, t), flat(0, s + d, t))
                })
                .collect();
            pairs.iter().map(|(a, b)| (a - 1.0) * (b - 1.0)).sum::<f64>() / pairs.len() as f64
        };
        let (at_half, at_full) = (cov(0.015) / (sd * sd), cov(0.03) / (sd * sd));
        assert!((at_half - 0.5).abs() < 0.07, "{at_half}");
        assert!((at_full - 1.0 / 16.0).abs() < 0.04, "{at_full}");
        // The stripe's mean is its profile blurred by the squared kernel (variance sigma² / 2,
        // sigma = grain / 2.355): across a 75 µm sheet, the mean over many points of the face.
        let mean_at = |d: f64| {
            (0..20_000)
                .map(|k| finish.speckled_profile(0, ((k % 200) as f64, (k / 200) as f64), d, [1.0, 0.0], 0.075))
                .sum::<f64>()
                / 20_000.0
        };
        let sigma2 = (0.03f64 / 2.3548).powi(2) / 2.0;
        let expected = |d: f64| {
            (0.0375f64 / (0.0375f64.powi(2) + sigma2).sqrt()) * (-d * d / (2.0 * (0.0375f64.powi(2) + sigma2))).exp()
        };
        for d in [0.0, 0.03, 0.06] {
            assert!((mean_at(d) - expected(d)).abs() < 0.03, "{d}: {} {}", mean_at(d), expected(d));
        }
        // Another laser has another field.
        let other: f64 = (0..2000).map(|k| (flat(1, k as f64, 0.0) - 1.0) * (samples[k] - 1.0)).sum();
        assert!((other / 2000.0).abs() < 0.1, "{}", other / 2000.0);
    }

    #[test]
    fn scratches_droplets_and_the_film_are_where_they_were_put() {
        let finish = SurfaceFinish {
            scratches: vec![Scratch { from_mm: [0.0, 0.0], to_mm: [2.0, 0.0], width_mm: 0.04, albedo_factor: 0.5 }],
            droplets: vec![Droplet { center_mm: [0.0, 3.0], radius_mm: 0.2, height_mm: 0.05 }],
            film: Some(OilFilm { from_deg: 150.0, span_deg: 200.0, outer_radius_mm: 5.0, albedo_factor: 0.1 }),
            ..SurfaceFinish::clean()
        };
        assert_eq!(finish.albedo_factor(1.0, 0.019), 0.5);
        assert_eq!(finish.albedo_factor(1.0, 0.021), 1.0);
        assert_eq!(finish.tone(2.01, 0.0), IN_SCRATCH);
        // The droplet's normal is the cap's: straight up at its centre, tilted outwards at its edge.
        let n = finish.droplet_at(0.0, 3.0).unwrap();
        assert!((n - Vector3::z()).norm() < 1e-12);
        let edge = finish.droplet_at(0.199, 3.0).unwrap();
        assert!(edge.x > 0.4 && (edge.norm() - 1.0).abs() < 1e-12, "{edge}");
        assert_eq!(finish.albedo_factor(0.0, 3.1), 0.9);
        // The film: from 150° through 350°, inside its waving edge.
        assert_eq!(finish.tone(-4.0, 0.0), UNDER_FILM);
        assert_eq!(finish.tone(0.0, -4.0), UNDER_FILM);
        assert_eq!(finish.tone(4.0, 0.5), 0);
        assert_eq!(finish.tone(0.0, 4.0), 0);
        assert_eq!(finish.tone(-6.0, 0.0), 0);
        assert!((finish.albedo_factor(-4.0, 0.0) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn the_mottle_stays_within_its_amplitude_and_varies_over_its_patches() {
        let finish = SurfaceFinish { mottle: 0.08, seed: 5, ..SurfaceFinish::clean() };
        let f: Vec<f64> =
            (0..10_000).map(|k| finish.albedo_factor((k % 100) as f64 * 0.05, (k / 100) as f64 * 0.05)).collect();
        assert!(f.iter().all(|v| (0.92..=1.08).contains(v)));
        let spread = f.iter().cloned().fold(0.0, f64::max) - f.iter().cloned().fold(2.0, f64::min);
        assert!(spread > 0.08, "{spread}");
        // Smooth: neighbours 10 µm apart differ little.
        let step = (finish.albedo_factor(1.0, 1.0) - finish.albedo_factor(1.01, 1.0)).abs();
        assert!(step < 0.005, "{step}");
    }
}
