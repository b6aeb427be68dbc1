//! Recordings of both streams, written by the observer (never by the
//! real-time threads): CSV, and MCAP, which Foxglove and PlotJuggler
//! open. The MCAP layout is documented in `docs/outputs.md` ("Recording").
//!
//! MCAP file `samples.mcap`, JSON messages with a JSON Schema per channel:
//!
//! | topic | schema | one message per |
//! | --- | --- | --- |
//! | `/plant/state` | `puma_ilc.JointState` | trial tick the plant published |
//! | `/controller/torque` | `puma_ilc.TorqueCommand` | answer the controller sent |
//! | `/plant/misses` | `puma_ilc.Miss` | rise of the plant's miss counter |
//!
//! Log time is Unix time (ns) of the sample's publish stamp, so that the
//! tools show wall-clock time; publish time is the raw CLOCK_MONOTONIC stamp,
//! the one the loop itself uses.

use loop_core::wire::{JointState, TorqueCommand};
use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::Path;

/// A recording format (`--record`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum RecordFormat {
    /// `samples.mcap`: Foxglove, PlotJuggler, the `mcap` tools.
    Mcap,
    /// `samples-state.csv` and `samples-torque.csv`.
    Csv,
    /// No sample files (the observer still counts and keeps the plotted trials).
    None,
}

/// File of the MCAP recording.
pub const MCAP_FILE: &str = "samples.mcap";
/// Header of `samples-state.csv` of `joints` joints (`q1..qN`, `qd1..qdN`).
pub fn state_csv_header(joints: usize) -> String {
    format!(
        "seq,trial,index,t_sched_ns,t_wake_ns,t_publish_ns,{},{},flags,misses",
        columns("q", joints),
        columns("qd", joints)
    )
}

/// Header of `samples-torque.csv` of `joints` joints (`tau1..tauN`).
pub fn torque_csv_header(joints: usize) -> String {
    format!(
        "seq,trial,{},t_receive_ns,t_send_ns,flags",
        columns("tau", joints)
    )
}

/// `q1,q2,...` for `joints` joints.
fn columns(name: &str, joints: usize) -> String {
    (1..=joints)
        .map(|j| format!("{name}{j}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// A rise of the plant's miss counter, seen in a state: the misses of the
/// ticks before `seq` that the previous state had not counted yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct MissEvent {
    /// The state that showed the rise.
    pub seq: u64,
    /// Its trial.
    pub trial: u32,
    /// Its tick.
    pub index: u32,
    /// The plant's miss counter in that state.
    pub misses_total: u32,
    /// By how much it rose.
    pub new_misses: u32,
    /// Publish stamp of that state (CLOCK_MONOTONIC, ns).
    pub t_publish_ns: u64,
}

/// Where the observer's samples of `N` joints go.
pub trait SampleSink<const N: usize = 3> {
    /// One trial state.
    fn state(&mut self, s: &JointState<N>) -> std::io::Result<()>;
    /// One answer.
    fn torque(&mut self, t: &TorqueCommand<N>) -> std::io::Result<()>;
    /// One rise of the miss counter.
    fn miss(&mut self, m: &MissEvent) -> std::io::Result<()>;
    /// Flushes and closes.
    fn finish(self: Box<Self>) -> std::io::Result<()>;
}

/// Opens the sinks of `formats` in `dir`.
pub fn open_sinks<const N: usize>(
    formats: &[RecordFormat],
    dir: &Path,
    cfg: &loop_core::Config,
) -> std::io::Result<Vec<Box<dyn SampleSink<N> + Send>>> {
    let mut out: Vec<Box<dyn SampleSink<N> + Send>> = Vec::new();
    for f in formats {
        match f {
            RecordFormat::Csv => out.push(Box::new(CsvSink::create(dir, N)?)),
            RecordFormat::Mcap => out.push(Box::new(McapSink::create(&dir.join(MCAP_FILE), cfg)?)),
            RecordFormat::None => {}
        }
    }
    Ok(out)
}

/// The two CSV files.
pub struct CsvSink {
    state: BufWriter<std::fs::File>,
    torque: BufWriter<std::fs::File>,
}

impl CsvSink {
    /// Creates both files and writes their headers, for `joints` joints.
    pub fn create(dir: &Path, joints: usize) -> std::io::Result<Self> {
        let open = |name: &str| -> std::io::Result<BufWriter<std::fs::File>> {
            Ok(BufWriter::with_capacity(
                1 << 20,
                std::fs::File::create(dir.join(name))?,
            ))
        };
        let mut state = open("samples-state.csv")?;
        let mut torque = open("samples-torque.csv")?;
        writeln!(state, "{}", state_csv_header(joints))?;
        writeln!(torque, "{}", torque_csv_header(joints))?;
        Ok(CsvSink { state, torque })
    }
}

impl<const N: usize> SampleSink<N> for CsvSink {
    fn state(&mut self, s: &JointState<N>) -> std::io::Result<()> {
        write!(
            self.state,
            "{},{},{},{},{},{},",
            s.seq, s.trial, s.index, s.t_sched_ns, s.t_wake_ns, s.t_publish_ns
        )?;
        for x in s.q.iter().chain(&s.qd) {
            write!(self.state, "{x:?},")?;
        }
        writeln!(self.state, "{},{}", s.flags, s.misses)
    }

    fn torque(&mut self, t: &TorqueCommand<N>) -> std::io::Result<()> {
        write!(self.torque, "{},{},", t.seq, t.trial)?;
        for x in &t.tau {
            write!(self.torque, "{x:?},")?;
        }
        writeln!(
            self.torque,
            "{},{},{}",
            t.t_receive_ns, t.t_send_ns, t.flags
        )
    }

    fn miss(&mut self, _: &MissEvent) -> std::io::Result<()> {
        Ok(()) // the state file's `misses` column carries them
    }

    fn finish(mut self: Box<Self>) -> std::io::Result<()> {
        self.state.flush()?;
        self.torque.flush()
    }
}

/// JSON Schema of `/plant/state`.
const STATE_SCHEMA: &str = r#"{"title":"puma_ilc.JointState","description":"The plant's state at one trial tick (wire layout JointState v2).","type":"object","properties":{"seq":{"type":"integer","description":"tick since the plant started"},"trial":{"type":"integer"},"index":{"type":"integer","description":"tick in the trial"},"t_sched_ns":{"type":"integer","description":"scheduled wake-up, CLOCK_MONOTONIC"},"t_wake_ns":{"type":"integer"},"t_publish_ns":{"type":"integer"},"q":{"type":"array","items":{"type":"number"},"description":"joint positions, rad"},"qd":{"type":"array","items":{"type":"number"},"description":"joint velocities, rad/s"},"flags":{"type":"integer","description":"FLAG_* bits"},"misses":{"type":"integer","description":"plant's miss counter"}}}"#;
/// JSON Schema of `/controller/torque`.
const TORQUE_SCHEMA: &str = r#"{"title":"puma_ilc.TorqueCommand","description":"The controller's answer to one state (wire layout TorqueCommand v2).","type":"object","properties":{"seq":{"type":"integer","description":"the state it answers"},"trial":{"type":"integer"},"tau":{"type":"array","items":{"type":"number"},"description":"joint torques, N m"},"t_receive_ns":{"type":"integer","description":"controller received the state, CLOCK_MONOTONIC"},"t_send_ns":{"type":"integer"},"flags":{"type":"integer"}}}"#;
/// JSON Schema of `/plant/misses`.
const MISS_SCHEMA: &str = r#"{"title":"puma_ilc.Miss","description":"A rise of the plant's miss counter, seen in the state `seq`.","type":"object","properties":{"seq":{"type":"integer"},"trial":{"type":"integer"},"index":{"type":"integer"},"misses_total":{"type":"integer"},"new_misses":{"type":"integer"},"t_publish_ns":{"type":"integer"}}}"#;

/// The MCAP recording.
pub struct McapSink {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    channels: [u16; 3],
    sequences: [u32; 3],
    offset_ns: i128,
}

fn mcap_err(e: mcap::McapError) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

impl McapSink {
    /// Creates the file, its schemas, channels and a `puma-ilc` metadata record.
    pub fn create(path: &Path, cfg: &loop_core::Config) -> std::io::Result<Self> {
        let file = BufWriter::with_capacity(1 << 20, std::fs::File::create(path)?);
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(format!(
                "puma-ilc-rt {}",
                bench_report::provenance::GIT_DESCRIBE
            ))
            .compression(Some(mcap::Compression::Zstd))
            .create(file)
            .map_err(mcap_err)?;
        let none = BTreeMap::new();
        let mut channel = |name: &str, schema: &str, topic: &str| -> std::io::Result<u16> {
            let id = writer
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(mcap_err)?;
            writer
                .add_channel(id, topic, "json", &none)
                .map_err(mcap_err)
        };
        let channels = [
            channel("puma_ilc.JointState", STATE_SCHEMA, "/plant/state")?,
            channel(
                "puma_ilc.TorqueCommand",
                TORQUE_SCHEMA,
                "/controller/torque",
            )?,
            channel("puma_ilc.Miss", MISS_SCHEMA, "/plant/misses")?,
        ];
        let metadata = mcap::records::Metadata {
            name: "puma-ilc".into(),
            metadata: BTreeMap::from([
                (
                    "build".to_string(),
                    bench_report::provenance::GIT_DESCRIBE.to_string(),
                ),
                ("period_us".to_string(), cfg.task.period_us.to_string()),
                (
                    "trial_seconds".to_string(),
                    cfg.task.trial_seconds.to_string(),
                ),
                ("trials".to_string(), cfg.task.trials.to_string()),
                ("services.prefix".to_string(), cfg.services.prefix.clone()),
            ]),
        };
        writer.write_metadata(&metadata).map_err(mcap_err)?;
        Ok(McapSink {
            writer,
            channels,
            sequences: [0; 3],
            offset_ns: common::intervals::monotonic_to_unix_offset_ns(),
        })
    }

    fn write(&mut self, which: usize, t_mono_ns: u64, json: &str) -> std::io::Result<()> {
        self.sequences[which] += 1;
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[which],
            sequence: self.sequences[which],
            log_time: (t_mono_ns as i128 + self.offset_ns).max(0) as u64,
            publish_time: t_mono_ns,
        };
        self.writer
            .write_to_known_channel(&header, json.as_bytes())
            .map_err(mcap_err)
    }
}

/// A float as JSON: shortest text that reads back to the same bits
/// (non-finite values, which JSON lacks, as null).
fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:?}")
    } else {
        "null".into()
    }
}

/// A joint vector as a JSON array.
fn joints<const N: usize>(v: &[f64; N]) -> String {
    let items: Vec<String> = v.iter().map(|x| num(*x)).collect();
    format!("[{}]", items.join(","))
}

impl<const N: usize> SampleSink<N> for McapSink {
    fn state(&mut self, s: &JointState<N>) -> std::io::Result<()> {
        let json = format!(
            r#"{{"seq":{},"trial":{},"index":{},"t_sched_ns":{},"t_wake_ns":{},"t_publish_ns":{},"q":{},"qd":{},"flags":{},"misses":{}}}"#,
            s.seq,
            s.trial,
            s.index,
            s.t_sched_ns,
            s.t_wake_ns,
            s.t_publish_ns,
            joints(&s.q),
            joints(&s.qd),
            s.flags,
            s.misses
        );
        self.write(0, s.t_publish_ns, &json)
    }

    fn torque(&mut self, t: &TorqueCommand<N>) -> std::io::Result<()> {
        let json = format!(
            r#"{{"seq":{},"trial":{},"tau":{},"t_receive_ns":{},"t_send_ns":{},"flags":{}}}"#,
            t.seq,
            t.trial,
            joints(&t.tau),
            t.t_receive_ns,
            t.t_send_ns,
            t.flags
        );
        self.write(1, t.t_send_ns, &json)
    }

    fn miss(&mut self, m: &MissEvent) -> std::io::Result<()> {
        let json = serde_json::to_string(m).map_err(std::io::Error::other)?;
        self.write(2, m.t_publish_ns, &json)
    }

    fn finish(mut self: Box<Self>) -> std::io::Result<()> {
        self.writer.finish().map_err(mcap_err)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mcap_reads_back_with_the_written_channels_and_messages() {
        let dir = std::env::temp_dir().join(format!("rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(MCAP_FILE);
        let mut sink: Box<dyn SampleSink> =
            Box::new(McapSink::create(&path, &loop_core::Config::default()).unwrap());
        let s = JointState {
            seq: 7,
            trial: 1,
            index: 2,
            q: [0.1, -1.0 / 3.0, f64::NAN],
            ..Default::default()
        };
        sink.state(&s).unwrap();
        sink.torque(&TorqueCommand {
            seq: 7,
            tau: [1.0, 2.0, 3.0],
            ..Default::default()
        })
        .unwrap();
        sink.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(msgs.len(), 2);
        assert_eq!(msgs[0].channel.topic, "/plant/state");
        assert_eq!(msgs[0].channel.message_encoding, "json");
        let v: serde_json::Value = serde_json::from_slice(&msgs[0].data).unwrap();
        assert_eq!(v["seq"], 7);
        assert_eq!(
            v["q"][1].as_f64().unwrap().to_bits(),
            (-1.0f64 / 3.0).to_bits()
        );
        assert!(v["q"][2].is_null());
        assert_eq!(msgs[1].channel.topic, "/controller/torque");
        let schema = msgs[1].channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        let _: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
    }
}
