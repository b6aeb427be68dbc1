//! What machine a figure was measured on: the preemption model (shared
//! with `bench doctor`) and the fingerprint that `bench ci` baselines carry.
//!
//! Everything reads files under a root path (`/` normally), so tests use
//! fake /proc and /sys trees.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The kernel's preemption model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preemption {
    /// PREEMPT_RT.
    Rt,
    /// Fully preemptible (PREEMPT, or PREEMPT_DYNAMIC booted with preempt=full).
    Full,
    /// PREEMPT_DYNAMIC in its default (voluntary) mode.
    Dynamic,
    /// Voluntary or no preemption.
    None,
}

impl Preemption {
    /// A short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rt => "PREEMPT_RT",
            Self::Full => "full",
            Self::Dynamic => "dynamic",
            Self::None => "none",
        }
    }
}

fn read(root: &Path, rel: &str) -> Option<String> {
    std::fs::read_to_string(root.join(rel))
        .ok()
        .map(|s| s.trim().to_string())
}

/// The CPU's name: `model name` on x86; on ARM the board's device-tree
/// model, else `arm <implementer>:<part>` from /proc/cpuinfo.
fn cpu_model(root: &Path) -> String {
    let cpuinfo = read(root, "proc/cpuinfo").unwrap_or_default();
    let field = |key: &str| {
        cpuinfo
            .lines()
            .filter(|l| l.starts_with(key))
            .find_map(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    let tree_model = || {
        read(root, "proc/device-tree/model")
            .or_else(|| read(root, "sys/firmware/devicetree/base/model"))
            .map(|m| m.trim_end_matches('\0').to_string())
            .filter(|m| !m.is_empty())
    };
    let arm_core = || {
        Some(format!(
            "arm {}:{}",
            field("CPU implementer")?,
            field("CPU part")?
        ))
    };
    field("model name")
        .or_else(tree_model)
        .or_else(arm_core)
        .unwrap_or_else(|| "unknown".to_string())
}

/// The preemption model from /proc/version, /proc/cmdline,
/// /sys/kernel/realtime and /boot/config-<release> under `root`.
pub fn preemption(root: &Path) -> Preemption {
    let version = read(root, "proc/version").unwrap_or_default();
    let cmdline = read(root, "proc/cmdline").unwrap_or_default();
    let release = version.split_whitespace().nth(2).unwrap_or("");
    let kconfig = read(root, &format!("boot/config-{release}")).unwrap_or_default();
    let realtime = read(root, "sys/kernel/realtime").as_deref() == Some("1");
    if realtime || version.contains("PREEMPT_RT") || kconfig.contains("CONFIG_PREEMPT_RT=y") {
        Preemption::Rt
    } else if cmdline.split_whitespace().any(|w| w == "preempt=full")
        || (version.contains("PREEMPT ") && !version.contains("PREEMPT_DYNAMIC"))
    {
        Preemption::Full
    } else if version.contains("PREEMPT_DYNAMIC") {
        Preemption::Dynamic
    } else {
        Preemption::None
    }
}

/// What a timing figure depends on, beyond the code: recorded in the CI
/// baseline and compared before timing checks are gated.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct Fingerprint {
    /// /proc/cpuinfo's first `model name` (x86); on ARM, where cpuinfo has
    /// none, the device tree's model, or the CPU's implementer and part.
    pub cpu_model: String,
    /// Online CPUs.
    pub cpus: usize,
    /// Kernel release (`uname -r`).
    pub kernel: String,
    /// Preemption model.
    pub preemption: Preemption,
    /// /sys/devices/system/cpu/isolated, as the kernel prints it ("" = none).
    pub isolated_cpus: String,
}

impl Fingerprint {
    /// This machine's (files under `root`).
    pub fn of(root: &Path) -> Self {
        let cpu_model = cpu_model(root);
        let cpus = read(root, "sys/devices/system/cpu/online")
            .and_then(|s| loop_core::config::parse_cpu_list(&s))
            .map_or(0, |v| v.len());
        let version = read(root, "proc/version").unwrap_or_default();
        Fingerprint {
            cpu_model,
            cpus,
            kernel: version.split_whitespace().nth(2).unwrap_or("?").to_string(),
            preemption: preemption(root),
            isolated_cpus: read(root, "sys/devices/system/cpu/isolated").unwrap_or_default(),
        }
    }

    /// A file name for this machine's baseline: CPU model, cores, kernel,
    /// preemption and isolated cores, lower case, `[a-z0-9.-]` only.
    pub fn file_name(&self) -> String {
        let mut raw = format!(
            "{}-{}cpu-{}-{}",
            self.cpu_model,
            self.cpus,
            self.kernel,
            self.preemption.name()
        );
        if !self.isolated_cpus.is_empty() {
            raw.push_str(&format!("-isolated-{}", self.isolated_cpus));
        }
        let mut name = String::new();
        for ch in raw.to_lowercase().chars() {
            let keep = ch.is_ascii_alphanumeric() || ch == '.';
            if keep {
                name.push(ch);
            } else if !name.ends_with('-') {
                name.push('-');
            }
        }
        format!("{}.json", name.trim_matches('-'))
    }

    /// The fields that differ from `other`, as `field: ours vs theirs`.
    pub fn differences(&self, other: &Fingerprint) -> Vec<String> {
        let mut d = Vec::new();
        let mut cmp = |what: &str, a: String, b: String| {
            if a != b {
                d.push(format!("{what}: {a:?} here, {b:?} in the baseline"));
            }
        };
        cmp("cpu model", self.cpu_model.clone(), other.cpu_model.clone());
        cmp("cpus", self.cpus.to_string(), other.cpus.to_string());
        cmp("kernel", self.kernel.clone(), other.kernel.clone());
        cmp(
            "preemption",
            self.preemption.name().into(),
            other.preemption.name().into(),
        );
        cmp(
            "isolated cpus",
            self.isolated_cpus.clone(),
            other.isolated_cpus.clone(),
        );
        d
    }
}

/// Where and how a report was measured: enough to tell two reports from
/// different machines, kernels, boots or builds apart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// Host name.
    pub host: String,
    /// Kernel release (`uname -r`).
    pub kernel_release: String,
    /// Kernel version string (`uname -v`: build number, preemption, date).
    pub kernel_version: String,
    /// The kernel command line (/proc/cmdline).
    pub kernel_cmdline: String,
    /// CPU model and online CPUs.
    pub cpu_model: String,
    /// Online CPUs.
    pub cpus: usize,
    /// Preemption model.
    pub preemption: Preemption,
    /// Isolated CPUs ("" = none).
    pub isolated_cpus: String,
    /// nohz_full CPUs ("" = none).
    pub nohz_full_cpus: String,
    /// `git describe` of the build that measured it.
    pub build: String,
    /// When the measurement started (ISO 8601, UTC).
    pub started_utc: String,
    /// The full command line of the measuring process.
    pub command_line: Vec<String>,
    /// `bench doctor`'s verdicts on this machine, for this configuration.
    pub doctor: Vec<crate::verdict::Verdict>,
}

impl Provenance {
    /// This machine's (files under `root`), for a run that started at
    /// `started_unix_s`, with `bench doctor`'s verdicts for its configuration.
    pub fn of(root: &Path, started_unix_s: u64, doctor: Vec<crate::verdict::Verdict>) -> Self {
        let f = Fingerprint::of(root);
        let nohz = read(root, "sys/devices/system/cpu/nohz_full").unwrap_or_default();
        Provenance {
            host: read(root, "proc/sys/kernel/hostname").unwrap_or_default(),
            kernel_release: read(root, "proc/sys/kernel/osrelease").unwrap_or(f.kernel),
            kernel_version: read(root, "proc/sys/kernel/version").unwrap_or_default(),
            kernel_cmdline: read(root, "proc/cmdline").unwrap_or_default(),
            cpu_model: f.cpu_model,
            cpus: f.cpus,
            preemption: f.preemption,
            isolated_cpus: f.isolated_cpus,
            // The kernel prints "(null)" when nohz_full is not set.
            nohz_full_cpus: if nohz == "(null)" {
                String::new()
            } else {
                nohz
            },
            build: GIT_DESCRIBE.into(),
            started_utc: crate::utc::utc_iso(started_unix_s),
            command_line: std::env::args().collect(),
            doctor,
        }
    }

    /// What differs in a way that makes timing figures incomparable (host,
    /// kernel, CPU, preemption, isolation), as `field: A vs B`.
    pub fn machine_differences(&self, other: &Provenance) -> Vec<String> {
        let mut d = Vec::new();
        let mut cmp = |what: &str, a: &str, b: &str| {
            if a != b {
                d.push(format!("{what}: {a:?} vs {b:?}"));
            }
        };
        cmp("host", &self.host, &other.host);
        cmp(
            "kernel release",
            &self.kernel_release,
            &other.kernel_release,
        );
        cmp(
            "kernel version",
            &self.kernel_version,
            &other.kernel_version,
        );
        cmp("cpu model", &self.cpu_model, &other.cpu_model);
        cmp("cpus", &self.cpus.to_string(), &other.cpus.to_string());
        cmp(
            "preemption",
            self.preemption.name(),
            other.preemption.name(),
        );
        cmp("isolated cpus", &self.isolated_cpus, &other.isolated_cpus);
        cmp(
            "nohz_full cpus",
            &self.nohz_full_cpus,
            &other.nohz_full_cpus,
        );
        d
    }
}

/// `git describe --always --dirty --tags` of the build, embedded by build.rs.
pub const GIT_DESCRIBE: &str = env!("PUMA_GIT_DESCRIBE");

#[cfg(test)]
mod tests {
    use super::*;

    fn tree(files: &[(&str, &str)]) -> std::path::PathBuf {
        let root =
            std::env::temp_dir().join(format!("machine-{}-{}", std::process::id(), files.len()));
        let _ = std::fs::remove_dir_all(&root);
        for (rel, text) in files {
            let p = root.join(rel);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
        }
        root
    }

    #[test]
    fn fingerprint_reads_the_machine_and_names_differences() {
        let root = tree(&[
            (
                "proc/cpuinfo",
                "processor\t: 0\nmodel name\t: Test CPU 9000\n",
            ),
            ("sys/devices/system/cpu/online", "0-3\n"),
            ("sys/devices/system/cpu/isolated", "2-3\n"),
            (
                "proc/version",
                "Linux version 6.1.0-rt #1 SMP PREEMPT_RT x\n",
            ),
        ]);
        let f = Fingerprint::of(&root);
        assert_eq!(f.cpu_model, "Test CPU 9000");
        assert_eq!(f.cpus, 4);
        assert_eq!(f.kernel, "6.1.0-rt");
        assert_eq!(f.preemption, Preemption::Rt);
        assert_eq!(f.isolated_cpus, "2-3");
        assert!(f.differences(&f).is_empty());
        let mut other = f.clone();
        other.kernel = "6.18".into();
        other.isolated_cpus = String::new();
        let d = f.differences(&other);
        assert_eq!(d.len(), 2, "{d:?}");
        assert!(d[0].starts_with("kernel: \"6.1.0-rt\""), "{d:?}");
    }

    #[test]
    fn an_arm_board_is_named_by_its_device_tree_or_its_core() {
        let cpuinfo = "processor\t: 0\nFeatures\t: fp asimd evtstrm crc32 cpuid\nCPU implementer\t: 0x41\nCPU part\t: 0xd08\n";
        let board = tree(&[
            ("proc/cpuinfo", cpuinfo),
            ("proc/device-tree/model", "Raspberry Pi 4 Model B Rev 1.4\0"),
        ]);
        assert_eq!(cpu_model(&board), "Raspberry Pi 4 Model B Rev 1.4");
        let server = tree(&[("proc/cpuinfo", cpuinfo)]);
        assert_eq!(cpu_model(&server), "arm 0x41:0xd08");
    }

    #[test]
    fn provenance_reads_the_machine_and_names_machine_differences() {
        let root = tree(&[
            ("proc/cpuinfo", "model name\t: Box 1\n"),
            ("sys/devices/system/cpu/online", "0-1\n"),
            ("sys/devices/system/cpu/nohz_full", "(null)\n"),
            ("proc/sys/kernel/hostname", "rig-7\n"),
            ("proc/sys/kernel/osrelease", "6.12.0\n"),
            ("proc/sys/kernel/version", "#1 SMP PREEMPT_DYNAMIC\n"),
            ("proc/cmdline", "quiet isolcpus=1\n"),
            (
                "proc/version",
                "Linux version 6.12.0 (x) #1 SMP PREEMPT_DYNAMIC\n",
            ),
        ]);
        let verdict = crate::verdict::Verdict {
            check: "preemption".into(),
            status: crate::verdict::Status::Pass,
            found: "PREEMPT_DYNAMIC".into(),
            fix: String::new(),
        };
        let p = Provenance::of(&root, 1_797_113_045, vec![verdict.clone()]);
        assert_eq!(p.host, "rig-7");
        assert_eq!(p.kernel_release, "6.12.0");
        assert_eq!(p.kernel_cmdline, "quiet isolcpus=1");
        assert_eq!(p.nohz_full_cpus, "");
        assert_eq!(p.started_utc, "2026-12-12T22:04:05Z");
        assert_eq!(p.preemption, Preemption::Dynamic);
        assert_eq!(p.doctor, vec![verdict]);
        assert!(p.machine_differences(&p).is_empty());
        let other = Provenance {
            host: "rig-8".into(),
            ..p.clone()
        };
        assert_eq!(
            p.machine_differences(&other),
            vec!["host: \"rig-7\" vs \"rig-8\""]
        );
    }

    #[test]
    fn git_describe_is_embedded() {
        assert!(!GIT_DESCRIBE.is_empty());
    }
}
