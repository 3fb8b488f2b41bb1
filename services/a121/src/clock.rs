//! The sensor's tick clock mapped onto the host's CLOCK_MONOTONIC, so a frame carries the
//! time it was measured, not the time its last byte happened to be read.
//!
//! Reading a frame takes its time on the wire (≈ 30 ms at 115200 baud) plus whatever the
//! host's scheduler adds, and that second part varies with the load. The sensor stamps each
//! frame with its own tick (the result info), which does not. The host time of tick 0 is
//! estimated as the least `arrival − wire time − tick time` seen: the frame that met the
//! least delay bounds it best (as in NTP's minimum filter). The estimate may drift up by
//! `drift_ppm` of the elapsed time, so a sensor crystal slower than the host's is followed,
//! and is never later than what the current frame allows.
//!
//! A tick that disagrees with the arrival by more than [`PLAUSIBLE_NS`] (a digit damaged
//! on the wire, yet still a number) is not believed: that frame gets its arrival time less
//! the wire time, and the clock stays as it was. Three such frames in a row mean the
//! sensor's clock itself restarted: the clock starts over from them.

/// Largest disagreement between a tick and its frame's arrival that is believed (ns).
pub const PLAUSIBLE_NS: i128 = 1_000_000_000;

/// Maps sensor ticks (u32, wrapping) to host nanoseconds.
#[derive(Debug, Clone)]
pub struct SensorClock {
    ticks_per_second: u64,
    drift_ppm: f64,
    /// Host time of tick 0 of the unwrapped tick count, and the host time it was last set.
    origin: Option<(i128, u64)>,
    /// The unwrapped tick count.
    last_tick: Option<u64>,
    /// Implausible ticks in a row.
    doubted: u32,
}

impl SensorClock {
    pub fn new(ticks_per_second: u64, drift_ppm: f64) -> Self {
        Self { ticks_per_second: ticks_per_second.max(1), drift_ppm, origin: None, last_tick: None, doubted: 0 }
    }

    /// Host time (ns) at which the frame stamped `tick` was measured, given that its last
    /// byte arrived at `arrived_ns` after `wire_ns` on the link.
    pub fn acquired(&mut self, tick: u32, arrived_ns: u64, wire_ns: u64) -> u64 {
        let sent_ns = arrived_ns.saturating_sub(wire_ns);
        let ticks = match self.last_tick {
            // Forward by the wrapped difference: the tick counter wraps at 2³².
            Some(last) => last + (tick.wrapping_sub(last as u32)) as u64,
            None => tick as u64,
        };
        let sensor_ns = (ticks as u128 * 1_000_000_000 / self.ticks_per_second as u128) as i128;
        if let Some((o, _)) = self.origin
            && (o + sensor_ns - sent_ns as i128).abs() > PLAUSIBLE_NS
        {
            self.doubted += 1;
            if self.doubted < 3 {
                return sent_ns;
            }
            // The sensor's clock restarted: start over from this frame.
            *self = Self::new(self.ticks_per_second, self.drift_ppm);
            return self.acquired(tick, arrived_ns, wire_ns);
        }
        self.doubted = 0;
        self.last_tick = Some(ticks);
        let bound = sent_ns as i128 - sensor_ns;
        let origin = match self.origin {
            Some((o, set_ns)) => {
                let drift = (arrived_ns.saturating_sub(set_ns) as f64 * self.drift_ppm * 1e-6) as i128;
                (o + drift).min(bound)
            }
            None => bound,
        };
        self.origin = Some((origin, arrived_ns));
        (origin + sensor_ns).max(0) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn jitter_on_the_host_does_not_reach_the_stamps() {
        // Frames measured every 50 ms from host time 1 s; each arrives 30 ms (wire) plus
        // 0–20 ms (scheduler) later.
        let mut c = SensorClock::new(1_000_000, 100.0);
        let mut worst = 0u64;
        for k in 0..200u64 {
            let measured = 1_000 * MS + k * 50 * MS;
            let delay = 30 * MS + (k * 7919 % 20) * MS;
            let stamp = c.acquired((k * 50_000) as u32, measured + delay, 30 * MS);
            if k >= 20 {
                worst = worst.max(stamp.abs_diff(measured));
            }
            assert!(stamp <= measured + delay - 30 * MS, "never later than the frame allows");
        }
        // After the first frames the least delay has been seen: the stamps are exact to
        // within the drift allowance.
        assert!(worst < MS / 10, "stamps off by up to {worst} ns");
    }

    #[test]
    fn a_damaged_tick_is_not_believed_and_a_restarted_clock_is_followed() {
        let mut c = SensorClock::new(1_000_000, 0.0);
        let at = |k: u64| 1_000 * MS + k * 50 * MS;
        for k in 0..10 {
            assert_eq!(c.acquired((k * 50_000) as u32, at(k) + 30 * MS, 30 * MS), at(k));
        }
        // One tick with a digit changed: that frame falls back to arrival − wire time...
        let damaged = c.acquired(900_000_000, at(10) + 35 * MS, 30 * MS);
        assert_eq!(damaged, at(10) + 5 * MS);
        // ...and the clock is as good as before for the next one.
        assert_eq!(c.acquired(11 * 50_000, at(11) + 30 * MS, 30 * MS), at(11));
        // The sensor rebooted: its ticks start again at 0. The first two such frames are
        // doubted (stamped on arrival: 10 ms late here), the third starts the clock over,
        // and from then on stamps are exact again, late arrival or not.
        for k in 12..20u64 {
            let late = if k == 14 { 0 } else { 10 * MS };
            let stamp = c.acquired(((k - 12) * 50_000) as u32, at(k) + 30 * MS + late, 30 * MS);
            let want = if k < 14 { at(k) + late } else { at(k) };
            assert_eq!(stamp, want, "frame {k}");
        }
    }

    #[test]
    fn the_tick_counter_wraps() {
        let mut c = SensorClock::new(1_000_000, 0.0);
        let before = u32::MAX - 10_000; // 10 ms before the wrap
        let a = c.acquired(before, 5_000 * MS, 0);
        let b = c.acquired(before.wrapping_add(50_000), 5_050 * MS, 0);
        assert_eq!(b - a, 50 * MS);
    }
}
