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
/// One field of a recorded sample, as every format names and documents it:
/// the CSV columns, the JSON message and its JSON Schema come from these.
#[derive(Debug, Clone, Copy)]
struct FieldDoc {
    name: &'static str,
    /// A joint vector (`name1..nameN` in CSV, an array of numbers in JSON);
    /// otherwise an integer.
    joints: bool,
    /// Its description in the schema ("" for none).
    about: &'static str,
}

const fn int(name: &'static str, about: &'static str) -> FieldDoc {
    FieldDoc {
        name,
        joints: false,
        about,
    }
}

const fn vector(name: &'static str, about: &'static str) -> FieldDoc {
    FieldDoc {
        name,
        joints: true,
        about,
    }
}

/// A field's value in one sample.
#[derive(Debug, Clone, Copy)]
enum Value<'a> {
    Int(u64),
    Joints(&'a [f64]),
}

/// The fields of `/plant/state` and `samples-state.csv`, in order.
const STATE_FIELDS: [FieldDoc; 10] = [
    int("seq", "tick since the plant started"),
    int("trial", ""),
    int("index", "tick in the trial"),
    int("t_sched_ns", "scheduled wake-up, CLOCK_MONOTONIC"),
    int("t_wake_ns", ""),
    int("t_publish_ns", ""),
    vector("q", "joint positions, rad"),
    vector("qd", "joint velocities, rad/s"),
    int("flags", "FLAG_* bits"),
    int("misses", "plant's miss counter"),
];

/// A state's values, in [`STATE_FIELDS`] order. The destructuring names
/// every field of the wire type, so a field added there does not compile
/// here until it is recorded.
fn state_values<const N: usize>(s: &JointState<N>) -> [Value<'_>; 10] {
    use Value::{Int, Joints};
    let JointState {
        seq,
        trial,
        index,
        t_sched_ns,
        t_wake_ns,
        t_publish_ns,
        q,
        qd,
        flags,
        misses,
    } = s;
    [
        Int(*seq),
        Int((*trial).into()),
        Int((*index).into()),
        Int(*t_sched_ns),
        Int(*t_wake_ns),
        Int(*t_publish_ns),
        Joints(q),
        Joints(qd),
        Int((*flags).into()),
        Int((*misses).into()),
    ]
}

/// The fields of `/controller/torque` and `samples-torque.csv`, in order.
const TORQUE_FIELDS: [FieldDoc; 6] = [
    int("seq", "the state it answers"),
    int("trial", ""),
    vector("tau", "joint torques, N m"),
    int(
        "t_receive_ns",
        "controller received the state, CLOCK_MONOTONIC",
    ),
    int("t_send_ns", ""),
    int("flags", ""),
];

/// A torque's values, in [`TORQUE_FIELDS`] order (every field of the wire
/// type, as for a state).
fn torque_values<const N: usize>(t: &TorqueCommand<N>) -> [Value<'_>; 6] {
    use Value::{Int, Joints};
    let TorqueCommand {
        seq,
        trial,
        flags,
        tau,
        t_receive_ns,
        t_send_ns,
    } = t;
    [
        Int(*seq),
        Int((*trial).into()),
        Joints(tau),
        Int(*t_receive_ns),
        Int(*t_send_ns),
        Int((*flags).into()),
    ]
}

/// Header of `samples-state.csv` of `joints` joints (`q1..qN`, `qd1..qdN`).
pub fn state_csv_header(joints: usize) -> String {
    csv_header(&STATE_FIELDS, joints)
}

/// Header of `samples-torque.csv` of `joints` joints (`tau1..tauN`).
pub fn torque_csv_header(joints: usize) -> String {
    csv_header(&TORQUE_FIELDS, joints)
}

/// The CSV header of `fields`, a joint vector as `name1..nameN`.
fn csv_header(fields: &[FieldDoc], joints: usize) -> String {
    let column = |f: &FieldDoc| match f.joints {
        true => (1..=joints)
            .map(|j| format!("{}{j}", f.name))
            .collect::<Vec<_>>()
            .join(","),
        false => f.name.to_string(),
    };
    fields.iter().map(column).collect::<Vec<_>>().join(",")
}

/// One CSV row of `values` (floats as the shortest text with their bits).
fn csv_row(out: &mut impl Write, values: &[Value<'_>]) -> std::io::Result<()> {
    for (i, v) in values.iter().enumerate() {
        let sep = if i + 1 == values.len() { "\n" } else { "," };
        match v {
            Value::Int(x) => write!(out, "{x}{sep}")?,
            Value::Joints(xs) => {
                for (j, x) in xs.iter().enumerate() {
                    let sep = if j + 1 == xs.len() { sep } else { "," };
                    write!(out, "{x:?}{sep}")?;
                }
            }
        }
    }
    Ok(())
}

/// One JSON message of `values`, named by `fields`.
fn json_message(fields: &[FieldDoc], values: &[Value<'_>]) -> String {
    let items: Vec<String> = fields
        .iter()
        .zip(values)
        .map(|(f, v)| match v {
            Value::Int(x) => format!("\"{}\":{x}", f.name),
            Value::Joints(xs) => format!("\"{}\":{}", f.name, joints(xs)),
        })
        .collect();
    format!("{{{}}}", items.join(","))
}

/// The JSON Schema of a message of `fields`.
fn json_schema(title: &str, about: &str, fields: &[FieldDoc]) -> String {
    let property = |f: &FieldDoc| {
        let ty = match f.joints {
            true => r#""type":"array","items":{"type":"number"}"#,
            false => r#""type":"integer""#,
        };
        match f.about {
            "" => format!("\"{}\":{{{ty}}}", f.name),
            about => format!("\"{}\":{{{ty},\"description\":\"{about}\"}}", f.name),
        }
    };
    let properties: Vec<String> = fields.iter().map(property).collect();
    format!(
        r#"{{"title":"{title}","description":"{about}","type":"object","properties":{{{}}}}}"#,
        properties.join(",")
    )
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
        csv_row(&mut self.state, &state_values(s))
    }

    fn torque(&mut self, t: &TorqueCommand<N>) -> std::io::Result<()> {
        csv_row(&mut self.torque, &torque_values(t))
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
fn state_schema() -> String {
    json_schema(
        "puma_ilc.JointState",
        "The plant's state at one trial tick (wire layout JointState v2).",
        &STATE_FIELDS,
    )
}

/// JSON Schema of `/controller/torque`.
fn torque_schema() -> String {
    json_schema(
        "puma_ilc.TorqueCommand",
        "The controller's answer to one state (wire layout TorqueCommand v2).",
        &TORQUE_FIELDS,
    )
}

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
            channel("puma_ilc.JointState", &state_schema(), "/plant/state")?,
            channel(
                "puma_ilc.TorqueCommand",
                &torque_schema(),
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
            offset_ns: loop_stats::intervals::monotonic_to_unix_offset_ns(),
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
fn joints(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| num(*x)).collect();
    format!("[{}]", items.join(","))
}

impl<const N: usize> SampleSink<N> for McapSink {
    fn state(&mut self, s: &JointState<N>) -> std::io::Result<()> {
        let json = json_message(&STATE_FIELDS, &state_values(s));
        self.write(0, s.t_publish_ns, &json)
    }

    fn torque(&mut self, t: &TorqueCommand<N>) -> std::io::Result<()> {
        let json = json_message(&TORQUE_FIELDS, &torque_values(t));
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

    fn formats_of<const N: usize>() -> [(String, String, String, String); 2] {
        let s = JointState::<N> {
            q: [0.5; N],
            ..Default::default()
        };
        let t = TorqueCommand::<N>::default();
        let row = |values: &[Value<'_>]| {
            let mut b = Vec::new();
            csv_row(&mut b, values).unwrap();
            String::from_utf8(b).unwrap()
        };
        [
            (
                state_csv_header(N),
                row(&state_values(&s)),
                json_message(&STATE_FIELDS, &state_values(&s)),
                state_schema(),
            ),
            (
                torque_csv_header(N),
                row(&torque_values(&t)),
                json_message(&TORQUE_FIELDS, &torque_values(&t)),
                torque_schema(),
            ),
        ]
    }

    fn keys(json: &str) -> Vec<String> {
        let v: serde_json::Value = serde_json::from_str(json).unwrap();
        let v = v.get("properties").unwrap_or(&v);
        v.as_object().unwrap().keys().cloned().collect()
    }

    #[test]
    fn every_format_has_the_same_fields_at_every_joint_count() {
        fn check<const N: usize>() {
            for (header, row, message, schema) in formats_of::<N>() {
                let columns = header.split(',').count();
                assert_eq!(
                    row.trim_end().split(',').count(),
                    columns,
                    "{header}\n{row}"
                );
                assert!(row.ends_with('\n') && !row.ends_with(",\n"), "{row:?}");
                assert_eq!(keys(&message), keys(&schema), "{message}\n{schema}");
                let v: serde_json::Value = serde_json::from_str(&message).unwrap();
                let scalars = v.as_object().unwrap().values();
                let width: usize = scalars.map(|x| x.as_array().map_or(1, Vec::len)).sum();
                assert_eq!(width, columns, "{message} against {header}");
            }
        }
        check::<1>();
        check::<3>();
        check::<6>();
        check::<7>();
    }
}
