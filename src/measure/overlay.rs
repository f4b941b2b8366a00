//! An overlay image for people: the LED image in grey with the laser image in red, the
//! stripe centres (green: used for the plane, yellow: not used), the rim edgels (cyan:
//! used, red: rejected), the fitted rim (magenta) and the centre (a white cross).
//!
//! It draws from the observations alone, so that a refusal, which carries what was seen up
//! to its stage, has an overlay too ([`draw_refusal`]).

use super::{MeasureError, Observations, SensorMeasurement};
use crate::vision::{Gray, Rgb};

/// Draws observations (px) over the two images of their capture; the result has the LED
/// image's size. Any part of the observations may be empty.
pub fn draw_observations(laser: &Gray, led: &Gray, observations: &Observations) -> Rgb {
    let (w, h) = (led.width, led.height);
    let scale = 255.0 / led.full_scale;
    let mut rgb = Rgb { width: w, height: h, data: vec![0; 3 * w * h] };
    for i in 0..w * h {
        let g = (led.data[i] * scale * 0.8) as u8;
        let l = (laser.data.get(i).copied().unwrap_or(0.0) * 255.0 / laser.full_scale) as u8;
        rgb.data[3 * i] = g.max(l);
        rgb.data[3 * i + 1] = g;
        rgb.data[3 * i + 2] = g;
    }
    for line in &observations.laser_px {
        for (p, used) in line {
            rgb.set(*p, if *used { [0, 255, 0] } else { [255, 255, 0] });
        }
    }
    for (p, used) in &observations.rim_px {
        rgb.set(*p, if *used { [0, 255, 255] } else { [255, 0, 0] });
    }
    let ring = &observations.fitted_rim_px;
    for (k, a) in ring.iter().enumerate() {
        let b = ring[(k + 1) % ring.len()];
        for s in 0..=20 {
            rgb.set(a + (b - a) * (s as f64 / 20.0), [255, 0, 255]);
        }
    }
    if let Some(c) = observations.center_px {
        for d in -12..=12 {
            rgb.set(c + nalgebra::Vector2::new(d as f64, 0.0), [255, 255, 255]);
            rgb.set(c + nalgebra::Vector2::new(0.0, d as f64), [255, 255, 255]);
        }
    }
    rgb
}

/// Draws a successful measurement.
pub fn draw_measurement(laser: &Gray, led: &Gray, m: &SensorMeasurement) -> Rgb {
    draw_observations(laser, led, &m.observations)
}

/// Draws what a refused measurement saw up to its failing stage; `None` when it carries
/// nothing seen (a decoding or pose error).
pub fn draw_refusal(laser: &Gray, led: &Gray, e: &MeasureError) -> Option<Rgb> {
    e.seen.as_ref().map(|seen| draw_observations(laser, led, &seen.observations))
}
