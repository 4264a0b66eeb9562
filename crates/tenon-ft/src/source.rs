//! One interface for every F/T sensor: the newest sample with its arrival time, and staleness
//! as an error.
//!
//! Guarded motion reads its source once per control cycle. A sample older than the source's
//! limit (by default two sample periods) is a fault, not a reading: the motion must stop, since
//! the TCS would otherwise judge contact on old data.

use std::time::{Duration, Instant};

use tenon_core::Wrench;

use crate::error::FtError;

/// One reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FtSample {
    /// The wrench in the sensor's frame, software zero applied (N, N m).
    pub wrench: Wrench,
    /// When it was received.
    pub received: Instant,
    /// Samples received so far, this one included.
    pub seq: u64,
}

/// What a source counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SourceStats {
    /// Valid samples.
    pub samples: u64,
    /// Samples known to be missing (sequence gaps).
    pub dropped: u64,
    /// Damaged frames or records.
    pub bad_frames: u64,
}

/// An F/T sensor.
pub trait FtSource {
    /// Reads what the sensor sent since the last call and returns the newest sample; an error
    /// if the stream failed or the newest sample is stale.
    fn poll(&mut self) -> Result<FtSample, FtError>;

    /// Software zero: later samples are relative to the newest one.
    fn zero(&mut self) -> Result<(), FtError>;

    /// The nominal time between samples.
    fn period(&self) -> Duration;

    /// What it counted.
    fn stats(&self) -> SourceStats;

    /// A short description (model, serial, address).
    fn describe(&self) -> String;
}

/// Staleness: `Err(Stale)` if `sample` is older than `limit` at `now`.
pub fn check_fresh(sample: &FtSample, now: Instant, limit: Duration) -> Result<(), FtError> {
    let age = now.saturating_duration_since(sample.received);
    if age > limit {
        Err(FtError::Stale { age, limit })
    } else {
        Ok(())
    }
}

/// The newest sample of a driver, with the software zero applied: the bookkeeping every
/// driver shares.
#[derive(Debug, Clone, Default)]
pub struct LatestSample {
    raw: Option<[f64; 6]>,
    sample: Option<FtSample>,
    offset: [f64; 6],
    seq: u64,
}

impl LatestSample {
    /// Takes a new reading `[F; M]` (N, N m, before the zero) received at `at`.
    pub fn record(&mut self, raw: [f64; 6], at: Instant) {
        self.raw = Some(raw);
        self.seq += 1;
        let zeroed: [f64; 6] = std::array::from_fn(|k| raw[k] - self.offset[k]);
        self.sample = Some(FtSample {
            wrench: Wrench::from_array(zeroed),
            received: at,
            seq: self.seq,
        });
    }

    /// The newest sample, if any arrived.
    pub fn get(&self) -> Option<FtSample> {
        self.sample
    }

    /// Software zero at the newest reading; `false` if none has arrived.
    pub fn zero(&mut self) -> bool {
        let Some(raw) = self.raw else { return false };
        self.offset = raw;
        if let Some(s) = self.sample.as_mut() {
            s.wrench = Wrench::ZERO;
        }
        true
    }
}
