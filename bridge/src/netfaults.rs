//! Network faults injected in the bridge itself (this project's test
//! kernels have no netem qdisc): a delay with uniform jitter and a loss
//! rate on the stream a bridge receives, drawn from a seeded generator so a
//! run's fates are known and reported tick by tick.

use loop_stats::bridge_report::InjectedFate;
use serde::{Deserialize, Serialize};

/// What to inject on the received loop stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct NetFaultSpec {
    /// Added delay (us).
    pub delay_us: u64,
    /// Uniform jitter around the delay, ± (us; at most the delay).
    pub jitter_us: u64,
    /// Share of samples dropped, 0..1.
    pub loss: f64,
    /// Seed of the generator.
    pub seed: u64,
}

impl NetFaultSpec {
    /// True when it injects anything.
    pub fn active(&self) -> bool {
        self.delay_us > 0 || self.loss > 0.0
    }

    /// The rule a spec must keep, as a sentence naming the flag.
    pub fn check(&self) -> Result<(), String> {
        if !(0.0..1.0).contains(&self.loss) {
            return Err(format!(
                "--inject-loss {}: must be a share in [0, 1)",
                self.loss
            ));
        }
        if self.jitter_us > self.delay_us {
            return Err(format!(
                "--inject-jitter-us {}: must be at most --inject-delay-us ({})",
                self.jitter_us, self.delay_us
            ));
        }
        Ok(())
    }
}

/// The fate of one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    /// Delivered after this many ns.
    Delay(u64),
    /// Dropped.
    Drop,
}

/// The seeded draw of fates.
#[derive(Debug, Clone)]
pub struct NetFaults {
    spec: NetFaultSpec,
    state: u64,
}

impl NetFaults {
    /// A generator for `spec`.
    pub fn new(spec: NetFaultSpec) -> Self {
        NetFaults {
            spec,
            state: spec.seed ^ 0x9e37_79b9_7f4a_7c15,
        }
    }

    /// splitmix64: small, fast and good enough to spread fates.
    fn next(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// A uniform draw in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// The next sample's fate.
    pub fn draw(&mut self) -> Fate {
        let s = self.spec;
        if s.loss > 0.0 && self.unit() < s.loss {
            return Fate::Drop;
        }
        let jitter = if s.jitter_us > 0 {
            (self.unit() * (2 * s.jitter_us + 1) as f64) as u64
        } else {
            0
        };
        Fate::Delay((s.delay_us + jitter).saturating_sub(s.jitter_us) * 1000)
    }
}

/// Injected fates a report holds (about 17 minutes at 1 kHz).
pub const MAX_FATES: usize = 1 << 20;

/// The faults of one received stream, applied sample by sample, with the
/// fate of each listed (preallocated: nothing grows while it forwards).
#[derive(Debug)]
pub struct Injector {
    faults: Option<NetFaults>,
    fates: Vec<InjectedFate>,
}

impl Injector {
    /// An injector for `spec` (inactive: it admits every sample).
    pub fn new(spec: NetFaultSpec) -> Self {
        let faults = spec.active().then(|| NetFaults::new(spec));
        let room = if faults.is_some() { MAX_FATES } else { 0 };
        Injector {
            faults,
            fates: Vec::with_capacity(room),
        }
    }

    /// The next fate of the sample of tick (`seq`, `trial`, `index`) that
    /// arrived at `t_in`: false when it is dropped; a delay is slept out
    /// (to `t_in` + the delay) before it returns true.
    pub fn admit(&mut self, seq: u64, trial: u32, index: u32, t_in: u64) -> bool {
        let Some(f) = self.faults.as_mut() else {
            return true;
        };
        let fate = f.draw();
        let delay_ns = match fate {
            Fate::Delay(d) => Some(d),
            Fate::Drop => None,
        };
        if self.fates.len() < self.fates.capacity() {
            let (seq, trial, index) = (seq, trial, index);
            self.fates.push(InjectedFate {
                seq,
                trial,
                index,
                delay_ns,
            });
        }
        match delay_ns {
            Some(d) => {
                loop_platform::clock::sleep_until(t_in + d);
                true
            }
            None => false,
        }
    }

    /// The fates, and whether more happened than the list holds.
    pub fn into_fates(self) -> (Vec<InjectedFate>, bool) {
        let full = self.fates.len() >= MAX_FATES;
        (self.fates, full)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fates_follow_the_spec_and_the_seed() {
        let spec = NetFaultSpec {
            delay_us: 300,
            jitter_us: 100,
            loss: 0.01,
            seed: 7,
        };
        let draw = |n| {
            let mut f = NetFaults::new(spec);
            (0..n).map(|_| f.draw()).collect::<Vec<_>>()
        };
        let fates = draw(100_000);
        assert_eq!(fates, draw(100_000), "the same seed, the same fates");
        let drops = fates.iter().filter(|f| **f == Fate::Drop).count();
        assert!((800..1200).contains(&drops), "1 % of 100 000: {drops}");
        let delays: Vec<u64> = fates
            .iter()
            .filter_map(|f| match f {
                Fate::Delay(d) => Some(*d),
                Fate::Drop => None,
            })
            .collect();
        assert_eq!(*delays.iter().min().unwrap(), 200_000);
        assert_eq!(*delays.iter().max().unwrap(), 400_000);
        let mean = delays.iter().sum::<u64>() as f64 / delays.len() as f64;
        assert!((mean - 300_000.0).abs() < 2_000.0, "mean {mean}");
    }

    #[test]
    fn an_injector_lists_each_fate_with_its_tick_and_admits_all_when_idle() {
        let mut idle = Injector::new(NetFaultSpec::default());
        assert!((0..100).all(|n| idle.admit(n, 1, n as u32, 0)));
        assert_eq!(idle.into_fates(), (vec![], false));
        let spec = NetFaultSpec {
            loss: 0.5,
            seed: 3,
            ..Default::default()
        };
        let mut inj = Injector::new(spec);
        let admitted: Vec<bool> = (0..200).map(|n| inj.admit(n, 2, n as u32 + 5, 0)).collect();
        let (fates, full) = inj.into_fates();
        assert!(!full);
        assert_eq!(fates.len(), 200);
        for (n, (f, a)) in fates.iter().zip(&admitted).enumerate() {
            assert_eq!((f.seq, f.trial, f.index), (n as u64, 2, n as u32 + 5));
            assert_eq!(
                f.delay_ns.is_some(),
                *a,
                "a dropped sample is listed without a delay"
            );
        }
        assert!(admitted.iter().any(|a| !a) && admitted.iter().any(|a| *a));
    }

    #[test]
    fn a_spec_out_of_its_rules_names_the_flag() {
        let bad = NetFaultSpec {
            loss: 1.0,
            ..Default::default()
        };
        assert!(bad.check().unwrap_err().contains("--inject-loss"));
        let bad = NetFaultSpec {
            delay_us: 10,
            jitter_us: 20,
            ..Default::default()
        };
        assert!(bad.check().unwrap_err().contains("--inject-jitter-us"));
        assert!(!NetFaultSpec::default().active());
    }
}
