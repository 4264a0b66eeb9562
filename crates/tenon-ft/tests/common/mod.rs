//! Helpers shared by the driver tests.
#![allow(dead_code)]

use std::time::{Duration, Instant};

use tenon_ft::FtSource;

/// Polls `ft` until a sample satisfies `cond`, or panics after 2 s.
pub fn poll_until(ft: &mut dyn FtSource, cond: impl Fn(&[f64; 6]) -> bool) -> [f64; 6] {
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        if let Ok(s) = ft.poll() {
            let w = s.wrench.to_array();
            if cond(&w) {
                return w;
            }
        }
        assert!(Instant::now() < deadline, "no such sample in 2 s");
        std::thread::sleep(Duration::from_millis(2));
    }
}
