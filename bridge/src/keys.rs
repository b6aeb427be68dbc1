//! The zenoh key expressions of one loop: `KEY-PREFIX/SERVICES-PREFIX/vN/...`,
//! with the wire layout version in every key, as in the iceoryx2 names.

use loop_core::wire::WIRE_LAYOUT_VERSION;

/// The keys of one loop on zenoh.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoopKeys {
    /// Plant → controller states.
    pub state: String,
    /// Controller → plant torques (with the remote bridge's stamps).
    pub torque: String,
    /// Plant → watchers telemetry.
    pub telemetry: String,
    /// The plant-side bridge's queryable: the loop contract.
    pub contract: String,
}

impl LoopKeys {
    /// The keys of `cfg`'s loop.
    pub fn new(cfg: &loop_core::Config) -> Self {
        let base = format!(
            "{}/{}/v{WIRE_LAYOUT_VERSION}",
            cfg.bridge.key_prefix, cfg.services.prefix
        );
        LoopKeys {
            state: format!("{base}/state"),
            torque: format!("{base}/torque"),
            telemetry: format!("{base}/telemetry"),
            contract: format!("{base}/contract"),
        }
    }
}

#[cfg(test)]
mod tests {
    use loop_core::wire::{TelemetrySnapshot, TELEMETRY_TRIALS, WIRE_LAYOUT_VERSION};
    use loop_core::wire_bytes::WireBytes;

    /// docs/cross-host.md, which outside readers are written against.
    const PAGE: &str = include_str!("../../docs/cross-host.md");

    /// The (offset, field, type, count) rows of the page's telemetry table.
    fn documented_layout() -> Vec<(usize, String, String, usize)> {
        let start = PAGE
            .find("<!-- telemetry-layout")
            .expect("the table's start");
        let end = PAGE.find("<!-- end telemetry-layout -->").expect("its end");
        PAGE[start..end]
            .lines()
            .filter_map(|l| {
                let c: Vec<&str> = l
                    .trim()
                    .trim_matches('|')
                    .split('|')
                    .map(str::trim)
                    .collect();
                let offset = c.first()?.parse().ok()?;
                Some((offset, c[1].into(), c[2].into(), c.get(3)?.parse().ok()?))
            })
            .collect()
    }

    /// A snapshot whose every value differs from every other.
    fn distinct() -> TelemetrySnapshot {
        let mut s = TelemetrySnapshot {
            number: 1,
            window_start_ns: 2,
            ticks: 3,
            wake_ns: [4, 5, 6],
            state_to_torque_ns: [7, 8, 9],
            answered: 10,
            misses_by_cause: [11, 12, 13, 14, 15, 16],
            records_dropped: 17,
            trial: 18,
            index: 19,
            trial_max_abs_e: 20.5,
            recent_first_trial: 21,
            recent_count: 22,
            ..Default::default()
        };
        for (i, e) in s.recent_max_abs_e.iter_mut().enumerate() {
            *e = 100.25 + i as f64;
        }
        s
    }

    /// Each field of `s` the table names, as the bits of its values.
    fn field(s: &TelemetrySnapshot, name: &str) -> Vec<u64> {
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect();
        match name {
            "number" => vec![s.number],
            "window_start_ns" => vec![s.window_start_ns],
            "ticks" => vec![s.ticks],
            "wake_ns" => s.wake_ns.to_vec(),
            "state_to_torque_ns" => s.state_to_torque_ns.to_vec(),
            "answered" => vec![s.answered],
            "misses_by_cause" => s.misses_by_cause.to_vec(),
            "records_dropped" => vec![s.records_dropped],
            "trial" => vec![s.trial.into()],
            "index" => vec![s.index.into()],
            "trial_max_abs_e" => bits(&[s.trial_max_abs_e]),
            "recent_first_trial" => vec![s.recent_first_trial.into()],
            "recent_count" => vec![s.recent_count.into()],
            "recent_max_abs_e" => bits(&s.recent_max_abs_e),
            other => panic!("docs/cross-host.md names a field the snapshot lacks: {other}"),
        }
    }

    #[test]
    fn the_documented_telemetry_layout_is_the_encoders() {
        let s = distinct();
        let mut bytes = vec![0u8; TelemetrySnapshot::LEN];
        s.encode_into(&mut bytes);
        let rows = documented_layout();
        assert_eq!(rows.len(), 14, "every field of the snapshot, once");
        let mut covered = 0;
        for (offset, name, ty, count) in &rows {
            let width = match ty.as_str() {
                "u32" => 4,
                "u64" | "f64" => 8,
                t => panic!("{name}: type {t}"),
            };
            let read: Vec<u64> = (0..*count)
                .map(|k| {
                    let at = offset + k * width;
                    let mut b = [0u8; 8];
                    b[..width].copy_from_slice(&bytes[at..at + width]);
                    u64::from_le_bytes(b)
                })
                .collect();
            assert_eq!(read, field(&s, name), "{name} at offset {offset}");
            assert_eq!(*offset, covered, "{name}: no gap, no overlap");
            covered += width * count;
        }
        assert_eq!(covered, TelemetrySnapshot::LEN);
        assert_eq!(rows.last().unwrap().3, TELEMETRY_TRIALS);
        let key = format!("`KEY-PREFIX/SERVICES-PREFIX/v{WIRE_LAYOUT_VERSION}/{{state,torque,telemetry,contract}}`");
        assert!(PAGE.contains(&key), "the page names the keys as {key}");
    }
}
