//! `bench doctor`: what this machine will and will not give a real-time
//! loop, one verdict per check with a one-line fix.
//!
//! Every check reads files under a root path (`/` by default), so tests point
//! it at fake /proc and /sys trees and every verdict is tested on any machine.

use bench_report::provenance::Preemption;
use bench_report::verdict::{Status, Verdict};
use loop_core::Config;
use std::path::{Path, PathBuf};

/// Arguments of `bench doctor`.
#[derive(Debug, Clone, clap::Args)]
pub struct DoctorArgs {
    #[command(flatten)]
    /// Configuration (the cores and priorities to check against).
    pub config: loop_platform::cli::ConfigArgs,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Read /proc, /sys, /dev and /boot under this folder (for tests).
    #[arg(long, default_value = "/", value_name = "DIR")]
    pub root: PathBuf,
}

struct Probe<'a> {
    root: &'a Path,
}

impl Probe<'_> {
    fn read(&self, rel: &str) -> Option<String> {
        std::fs::read_to_string(self.root.join(rel.trim_start_matches('/')))
            .ok()
            .map(|s| s.trim().to_string())
    }
    fn exists(&self, rel: &str) -> bool {
        self.root.join(rel.trim_start_matches('/')).exists()
    }
    fn path(&self, rel: &str) -> PathBuf {
        self.root.join(rel.trim_start_matches('/'))
    }
}

fn v(check: &str, status: Status, found: impl Into<String>, fix: impl Into<String>) -> Verdict {
    Verdict {
        check: check.into(),
        status,
        found: found.into(),
        fix: if matches!(status, Status::Pass | Status::NotApplicable) {
            String::new()
        } else {
            fix.into()
        },
    }
}

/// Parses a kernel CPU list (`1,3-5`); what does not parse counts as none.
fn parse_cpu_list(s: &str) -> Vec<usize> {
    loop_core::config::parse_cpu_list(s).unwrap_or_default()
}

/// The value of `key=` on a kernel command line (isolcpus may carry flags: `isolcpus=domain,managed_irq,1`).
fn cmdline_cpus(cmdline: &str, key: &str) -> Option<Vec<usize>> {
    cmdline
        .split_whitespace()
        .find_map(|w| w.strip_prefix(&format!("{key}=")))
        .map(|v| {
            let cpus: String = v
                .split(',')
                .filter(|p| p.chars().next().is_some_and(|c| c.is_ascii_digit()))
                .collect::<Vec<_>>()
                .join(",");
            parse_cpu_list(&cpus)
        })
}

/// The CPU architecture a machine's files describe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Arch {
    /// x86-64: CPU flags in /proc/cpuinfo, DMI, ACPI idle states.
    X86_64,
    /// 64-bit ARM: no CPU flags of x86's kind; boards describe themselves
    /// in a device tree, servers in DMI.
    Aarch64,
    /// Anything else: only the architecture-neutral checks say more than n/a.
    Other,
}

impl Arch {
    /// Read from the files under the root: `/proc/sys/kernel/arch` (Linux
    /// 6.0 and later), else the shape of `/proc/cpuinfo`, else the
    /// architecture this program was built for.
    fn of(p: &Probe) -> Arch {
        let named = |name: &str| match name {
            "x86_64" => Arch::X86_64,
            "aarch64" => Arch::Aarch64,
            _ => Arch::Other,
        };
        if let Some(name) = p.read("proc/sys/kernel/arch") {
            return named(&name);
        }
        let cpuinfo = p.read("proc/cpuinfo").unwrap_or_default();
        let has = |key: &str| cpuinfo.lines().any(|l| l.starts_with(key));
        if has("CPU implementer") {
            Arch::Aarch64
        } else if has("vendor_id") || has("flags") {
            Arch::X86_64
        } else {
            named(std::env::consts::ARCH)
        }
    }

    /// Debian's name for it, as in `linux-image-rt-<name>`.
    fn debian(self) -> &'static str {
        match self {
            Arch::X86_64 => "amd64",
            Arch::Aarch64 => "arm64",
            Arch::Other => "<arch>",
        }
    }
}

/// What every check reads: the files under the root, the configuration,
/// and the real-time cores it asks for.
struct Machine<'a> {
    p: Probe<'a>,
    arch: Arch,
    root: &'a Path,
    cfg: &'a Config,
    rt_cpus: Vec<usize>,
    cpus_text: String,
    cmdline: String,
    kconfig: String,
}

impl<'a> Machine<'a> {
    fn new(root: &'a Path, cfg: &'a Config) -> Self {
        let p = Probe { root };
        let mut rt_cpus: Vec<usize> = [cfg.rt.plant_cpu, cfg.rt.controller_cpu]
            .iter()
            .filter_map(|c| usize::try_from(*c).ok())
            .collect();
        rt_cpus.sort_unstable();
        rt_cpus.dedup();
        let cpus_text = rt_cpus
            .iter()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join(",");
        let version = p.read("proc/version").unwrap_or_default();
        let release = version.split_whitespace().nth(2).unwrap_or("").to_string();
        Machine {
            arch: Arch::of(&p),
            cmdline: p.read("proc/cmdline").unwrap_or_default(),
            kconfig: p
                .read(&format!("boot/config-{release}"))
                .unwrap_or_default(),
            p,
            root,
            cfg,
            rt_cpus,
            cpus_text,
        }
    }
}

/// One check: its verdicts on a machine.
type Check = fn(&Machine) -> Vec<Verdict>;

/// Every check, in the order of the table.
const CHECKS: [Check; 13] = [
    preemption,
    core_isolation,
    frequency_governor,
    limits,
    rt_throttling,
    shm,
    timer_migration,
    interrupts,
    huge_pages,
    clocksource,
    virtual_machine,
    dma_latency,
    service,
];

/// Where and on what a run of `cfg` that started at `started_unix_s` is
/// measured, with this machine's verdicts for it (files under `root`).
pub fn provenance(
    root: &Path,
    cfg: &Config,
    started_unix_s: u64,
) -> bench_report::provenance::Provenance {
    bench_report::provenance::Provenance::of(root, started_unix_s, diagnose(root, cfg))
}

/// Runs every check for the cores and priorities of `cfg` (files under `root`).
pub fn diagnose(root: &Path, cfg: &Config) -> Vec<Verdict> {
    let m = Machine::new(root, cfg);
    CHECKS.iter().flat_map(|check| check(&m)).collect()
}

/// Checks 13 to 17: what the systemd service needs.
fn service(m: &Machine) -> Vec<Verdict> {
    service_checks(&m.p, &m.rt_cpus, &m.kconfig)
}

/// Check 1: preemption model.
fn preemption(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let root = m.root;
    let version = p.read("proc/version").unwrap_or_default();
    let rt_image = format!("linux-image-rt-{}", m.arch.debian());
    let preempt = match bench_report::provenance::preemption(root) {
        Preemption::Rt => v("kernel preemption", Status::Pass, "PREEMPT_RT", ""),
        Preemption::Full => v(
            "kernel preemption",
            Status::Warn,
            "fully preemptible, not PREEMPT_RT",
            format!("install a PREEMPT_RT kernel (Debian: apt-get install {rt_image})"),
        ),
        Preemption::Dynamic => v(
            "kernel preemption",
            Status::Warn,
            "PREEMPT_DYNAMIC (voluntary unless preempt=full)",
            format!("install a PREEMPT_RT kernel (Debian: {rt_image}), or at least boot with preempt=full"),
        ),
        Preemption::None => v(
            "kernel preemption",
            Status::Warn,
            format!(
                "not preemptible ({})",
                version.split('#').nth(1).unwrap_or("?").trim()
            ),
            format!("install a PREEMPT_RT kernel (Debian: {rt_image})"),
        ),
    };
    vec![preempt]
}

/// Check 2: core isolation of the real-time cores.
fn core_isolation(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let rt_cpus = &m.rt_cpus;
    let cpus_text = &m.cpus_text;
    let cmdline = &m.cmdline;
    let mut out = Vec::new();
    for key in ["isolcpus", "nohz_full", "rcu_nocbs"] {
        let mut listed = cmdline_cpus(cmdline, key).unwrap_or_default();
        if key == "isolcpus" {
            if let Some(iso) = p.read("sys/devices/system/cpu/isolated") {
                listed.extend(parse_cpu_list(&iso));
            }
        }
        let missing: Vec<usize> = rt_cpus
            .iter()
            .copied()
            .filter(|c| !listed.contains(c))
            .collect();
        out.push(if rt_cpus.is_empty() {
            v(key, Status::Warn, "no core is configured (rt.*-cpu = -1)", "pin the loop: rt.plant-cpu and rt.controller-cpu")
        } else if missing.is_empty() {
            v(key, Status::Pass, format!("cores {cpus_text} listed"), "")
        } else {
            v(
                key,
                Status::Warn,
                format!("real-time core(s) {} not in {key}", missing.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(",")),
                format!("add `isolcpus={cpus_text} nohz_full={cpus_text} rcu_nocbs={cpus_text}` to the kernel command line (see deploy/README.md)"),
            )
        });
    }
    out
}

/// Check 3: CPU frequency governor.
fn frequency_governor(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let rt_cpus = &m.rt_cpus;
    let cpus_text = &m.cpus_text;
    let mut govs = Vec::new();
    for c in rt_cpus {
        if let Some(g) = p.read(&format!(
            "sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
        )) {
            govs.push((*c, g));
        }
    }
    vec![if govs.is_empty() {
        v(
            "cpu frequency governor",
            Status::Pass,
            "no frequency scaling exposed (fixed clock or VM)",
            "",
        )
    } else if govs.iter().all(|(_, g)| g == "performance") {
        v("cpu frequency governor", Status::Pass, "performance", "")
    } else {
        let slow: Vec<String> = govs
            .iter()
            .filter(|(_, g)| g != "performance")
            .map(|(c, g)| format!("cpu{c}: {g}"))
            .collect();
        v("cpu frequency governor", Status::Warn, slow.join(", "), format!("echo performance | tee /sys/devices/system/cpu/cpu{{{cpus_text}}}/cpufreq/scaling_governor"))
    }]
}

/// Check 4: limits and capabilities of this process.
fn limits(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let cfg = m.cfg;
    let mut out = Vec::new();
    let limits = p.read("proc/self/limits").unwrap_or_default();
    let limit = |name: &str| -> Option<String> {
        limits.lines().find(|l| l.starts_with(name)).and_then(|l| {
            l[name.len()..]
                .split_whitespace()
                .next()
                .map(str::to_string)
        })
    };
    let caps = p
        .read("proc/self/status")
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("CapEff:"))
                .map(|l| l[7..].trim().to_string())
        })
        .and_then(|h| u64::from_str_radix(&h, 16).ok())
        .unwrap_or(0);
    let cap_sys_nice = caps & (1 << 23) != 0;
    let cap_ipc_lock = caps & (1 << 14) != 0;
    let want_prio = cfg.rt.plant_priority.max(cfg.rt.controller_priority);
    let rtprio = limit("Max realtime priority")
        .and_then(|x| x.parse::<i64>().ok())
        .unwrap_or(0);
    out.push(if want_prio == 0 {
        v("RLIMIT_RTPRIO", Status::Pass, "no SCHED_FIFO configured", "")
    } else if cap_sys_nice {
        v("RLIMIT_RTPRIO", Status::Pass, format!("CAP_SYS_NICE held (limit {rtprio})"), "")
    } else if rtprio >= want_prio as i64 {
        v("RLIMIT_RTPRIO", Status::Pass, format!("{rtprio} >= priority {want_prio}"), "")
    } else {
        v(
            "RLIMIT_RTPRIO",
            Status::Fail,
            format!("{rtprio} < priority {want_prio}, no CAP_SYS_NICE: SCHED_FIFO will be refused"),
            "LimitRTPRIO=99 in the unit, `@realtime - rtprio 99` in /etc/security/limits.d, or AmbientCapabilities=CAP_SYS_NICE",
        )
    });
    let memlock = limit("Max locked memory").unwrap_or_default();
    out.push(if !cfg.rt.lock_memory {
        v("RLIMIT_MEMLOCK", Status::Pass, "mlockall not configured", "")
    } else if memlock == "unlimited" || cap_ipc_lock {
        v("RLIMIT_MEMLOCK", Status::Pass, if cap_ipc_lock { "CAP_IPC_LOCK held".to_string() } else { "unlimited".to_string() }, "")
    } else {
        v(
            "RLIMIT_MEMLOCK",
            Status::Warn,
            format!("{memlock} bytes: mlockall(MCL_CURRENT|MCL_FUTURE) will be refused"),
            "LimitMEMLOCK=infinity in the unit, or `@realtime - memlock unlimited` in /etc/security/limits.d",
        )
    });
    out
}

/// Check 5: real-time throttling.
fn rt_throttling(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let runtime = p
        .read("proc/sys/kernel/sched_rt_runtime_us")
        .and_then(|x| x.parse::<i64>().ok());
    let period = p
        .read("proc/sys/kernel/sched_rt_period_us")
        .and_then(|x| x.parse::<i64>().ok())
        .unwrap_or(1_000_000);
    vec![match runtime {
        Some(-1) => v("sched_rt_runtime_us", Status::Warn, "-1: no throttling; a runaway FIFO thread can hang the core", "keep the default 950000 unless you know why"),
        Some(r) if r * 100 >= period * 90 => v("sched_rt_runtime_us", Status::Pass, format!("{r} per {period} us (a busy-polling FIFO thread would be throttled: `spin` runs at SCHED_OTHER)"), ""),
        Some(r) => v("sched_rt_runtime_us", Status::Warn, format!("{r} per {period} us: real-time tasks throttled early"), "sysctl kernel.sched_rt_runtime_us=950000"),
        None => v("sched_rt_runtime_us", Status::Warn, "unreadable", "check /proc/sys/kernel/sched_rt_runtime_us"),
    }]
}

/// Check 6: /dev/shm.
fn shm(m: &Machine) -> Vec<Verdict> {
    vec![shm_verdict(&m.p)]
}

/// Check 7: timer migration.
fn timer_migration(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    vec![match p.read("proc/sys/kernel/timer_migration").as_deref() {
        Some("0") => v("timer_migration", Status::Pass, "0", ""),
        Some(x) => v(
            "timer_migration",
            Status::Warn,
            format!("{x}: timers may migrate onto the real-time cores"),
            "sysctl kernel.timer_migration=0",
        ),
        None => v(
            "timer_migration",
            Status::Pass,
            "not present on this kernel",
            "",
        ),
    }]
}

/// Check 8: irqbalance and the IRQ affinity of the real-time cores.
fn interrupts(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let rt_cpus = &m.rt_cpus;
    let cpus_text = &m.cpus_text;
    let mut out = Vec::new();
    let irqbalance = std::fs::read_dir(p.path("proc"))
        .map(|d| {
            d.filter_map(|e| e.ok()).any(|e| {
                std::fs::read_to_string(e.path().join("comm"))
                    .is_ok_and(|c| c.trim() == "irqbalance")
            })
        })
        .unwrap_or(false);
    out.push(if irqbalance {
        v("irqbalance", Status::Warn, "running: it moves interrupts onto the real-time cores", format!("systemctl disable --now irqbalance, or IRQBALANCE_BANNED_CPULIST={cpus_text} in /etc/default/irqbalance"))
    } else {
        v("irqbalance", Status::Pass, "not running", "")
    });
    let mut on_rt = Vec::new();
    if let Ok(d) = std::fs::read_dir(p.path("proc/irq")) {
        for e in d.filter_map(|e| e.ok()) {
            let name = e.file_name().to_string_lossy().to_string();
            if !name.chars().all(|c| c.is_ascii_digit()) {
                continue;
            }
            if let Ok(list) = std::fs::read_to_string(e.path().join("smp_affinity_list")) {
                if parse_cpu_list(list.trim())
                    .iter()
                    .any(|c| rt_cpus.contains(c))
                {
                    on_rt.push(name);
                }
            }
        }
    }
    on_rt.sort_by_key(|n| n.parse::<u32>().unwrap_or(0));
    out.push(if on_rt.is_empty() {
        v("irq affinity", Status::Pass, format!("no interrupt may run on cores {cpus_text}"), "")
    } else {
        v(
            "irq affinity",
            Status::Warn,
            format!("{} interrupt(s) may run on cores {cpus_text} (irq {})", on_rt.len(), on_rt.iter().take(8).cloned().collect::<Vec<_>>().join(",")),
            "write the housekeeping cores to /proc/irq/*/smp_affinity_list (deploy/README.md), or boot with isolcpus=managed_irq,...",
        )
    });
    out
}

/// Check 9: transparent huge pages.
fn huge_pages(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let thp = p
        .read("sys/kernel/mm/transparent_hugepage/enabled")
        .unwrap_or_default();
    vec![if thp.contains("[always]") {
        v("transparent huge pages", Status::Warn, "always: compaction can stall the loop", "echo madvise > /sys/kernel/mm/transparent_hugepage/enabled (or transparent_hugepage=madvise)")
    } else if thp.is_empty() {
        v("transparent huge pages", Status::Pass, "not present", "")
    } else {
        v("transparent huge pages", Status::Pass, thp.clone(), "")
    }]
}

/// Check 10: clocksource.
fn clocksource(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let cs = p
        .read("sys/devices/system/clocksource/clocksource0/current_clocksource")
        .unwrap_or_default();
    vec![match cs.as_str() {
        "tsc" | "kvm-clock" | "arch_sys_counter" => v("clocksource", Status::Pass, cs.clone(), ""),
        "" => v(
            "clocksource",
            Status::Warn,
            "unknown",
            "check /sys/devices/system/clocksource",
        ),
        other => v(
            "clocksource",
            Status::Warn,
            format!("{other}: slow clock reads"),
            "boot with clocksource=tsc if the TSC is stable (tsc=reliable)",
        ),
    }]
}

/// Check 11: virtual machine.
fn virtual_machine(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let dmi = [
        p.read("sys/class/dmi/id/sys_vendor"),
        p.read("sys/class/dmi/id/product_name"),
    ];
    let vm_words = [
        "QEMU",
        "KVM",
        "VMware",
        "VirtualBox",
        "Xen",
        "Amazon EC2",
        "Microsoft Corporation",
        "Google",
        "Firecracker",
        "linux,dummy-virt",
    ];
    let tree_model = p
        .read("proc/device-tree/model")
        .or_else(|| p.read("sys/firmware/devicetree/base/model"))
        .map(|m| m.trim_end_matches('\0').to_string());
    let named = dmi.iter().chain([&tree_model]).flatten();
    let vm_word = named
        .clone()
        .find_map(|text| vm_words.iter().find(|w| text.contains(*w)));
    let sign = match m.arch {
        Arch::X86_64 => p
            .read("proc/cpuinfo")
            .unwrap_or_default()
            .lines()
            .any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor"))
            .then_some("hypervisor cpu flag"),
        // No CPU flag tells on ARM: a guest's device tree has a hypervisor
        // node, and Xen guests have /sys/hypervisor/type.
        _ => (p.exists("proc/device-tree/hypervisor")
            || p.exists("sys/firmware/devicetree/base/hypervisor")
            || p.read("sys/hypervisor/type").is_some_and(|t| !t.is_empty()))
        .then_some("hypervisor node"),
    };
    let described = named.clone().next().is_some() || m.arch == Arch::X86_64;
    vec![if let Some(why) = vm_word.copied().or(sign) {
        v(
            "virtual machine",
            Status::Warn,
            format!("yes ({why})"),
            "the host can stall a vCPU for milliseconds: measure on bare metal before trusting tails (bench jitter)",
        )
    } else if described {
        let what = named
            .clone()
            .next()
            .map_or("bare metal".to_string(), |n| format!("bare metal ({n})"));
        v("virtual machine", Status::Pass, what, "")
    } else {
        v(
            "virtual machine",
            Status::NotApplicable,
            "cannot tell: the CPU-flag test is x86-only, and this machine has neither DMI nor a device tree",
            "",
        )
    }]
}

/// Check 12: /dev/cpu_dma_latency.
fn dma_latency(m: &Machine) -> Vec<Verdict> {
    let p = &m.p;
    let dma = p.path("dev/cpu_dma_latency");
    vec![if !p.exists("dev/cpu_dma_latency") {
        v(
            "/dev/cpu_dma_latency",
            Status::Warn,
            "absent: deep idle states add wake-up latency",
            match m.arch {
                Arch::X86_64 => "enable CONFIG_PM_QOS or boot with idle=poll / intel_idle.max_cstate=1",
                _ => "enable CONFIG_PM_QOS or boot with cpuidle.off=1 (the board's idle states stay off)",
            },
        )
    } else if std::fs::OpenOptions::new().write(true).open(&dma).is_ok() {
        v(
            "/dev/cpu_dma_latency",
            Status::Pass,
            "writable: held at 0 during runs",
            "",
        )
    } else {
        v(
            "/dev/cpu_dma_latency",
            Status::Warn,
            "not writable by this user: idle states stay deep (about +35 us per wake-up here)",
            "run as root, or a udev rule granting the service user write access",
        )
    }]
}

/// The user the shipped units run as (deploy/sysusers.d/puma-ilc.conf).
pub const SERVICE_USER: &str = "puma-ilc";

/// The id of `name` in a passwd or group file (`name:x:id:...`).
fn id_of(file: &str, name: &str) -> Option<u32> {
    file.lines()
        .find(|l| l.split(':').next() == Some(name))
        .and_then(|l| l.split(':').nth(2)?.parse().ok())
}

/// What the systemd service needs beyond a real-time machine (checks 13-17).
fn service_checks(p: &Probe, rt_cpus: &[usize], kconfig: &str) -> Vec<Verdict> {
    let install = "sudo deploy/install.sh (it applies deploy/sysusers.d and deploy/udev)";
    vec![
        service_user(p, install),
        dma_group(p, install),
        smt_siblings(p, rt_cpus),
        rt_group_sched(p, kconfig),
        nmi_watchdog(p),
    ]
}

// 13. The service user.
fn service_user(p: &Probe, install: &str) -> Verdict {
    match id_of(&p.read("etc/passwd").unwrap_or_default(), SERVICE_USER) {
        Some(uid) => v(
            "service user",
            Status::Pass,
            format!("{SERVICE_USER} (uid {uid})"),
            "",
        ),
        None => v(
            "service user",
            Status::Warn,
            format!("no user {SERVICE_USER}: the systemd units cannot start"),
            install,
        ),
    }
}

// 14. The service group may open /dev/cpu_dma_latency.
fn dma_group(p: &Probe, install: &str) -> Verdict {
    use std::os::unix::fs::MetadataExt;
    let Ok(meta) = std::fs::metadata(p.path("dev/cpu_dma_latency")) else {
        return v(
            "service dma-latency",
            Status::Pass,
            "no /dev/cpu_dma_latency (see check 12)",
            "",
        );
    };
    let gid = id_of(&p.read("etc/group").unwrap_or_default(), SERVICE_USER);
    let mode = meta.mode() & 0o777;
    if gid == Some(meta.gid()) && mode & 0o060 == 0o060 {
        v(
            "service dma-latency",
            Status::Pass,
            format!("group {SERVICE_USER} may write it (mode {mode:04o})"),
            "",
        )
    } else {
        v(
            "service dma-latency",
            Status::Warn,
            format!("gid {} mode {mode:04o}: the service user cannot hold it at 0", meta.gid()),
            format!("{install}; or chgrp {SERVICE_USER} /dev/cpu_dma_latency && chmod 0660 /dev/cpu_dma_latency"),
        )
    }
}

// 15. SMT siblings of the real-time cores.
fn smt_siblings(p: &Probe, rt_cpus: &[usize]) -> Verdict {
    let isolated = parse_cpu_list(
        &p.read("sys/devices/system/cpu/isolated")
            .unwrap_or_default(),
    );
    let mut busy = Vec::new();
    for &c in rt_cpus {
        let list = p
            .read(&format!(
                "sys/devices/system/cpu/cpu{c}/topology/thread_siblings_list"
            ))
            .unwrap_or_default();
        for s in parse_cpu_list(&list).into_iter().filter(|&s| s != c) {
            if !isolated.contains(&s) {
                busy.push(format!("cpu {c} shares its core with cpu {s}"));
            }
        }
    }
    if busy.is_empty() {
        v(
            "SMT sibling",
            Status::Pass,
            "no busy sibling of a real-time core",
            "",
        )
    } else {
        v(
            "SMT sibling",
            Status::Warn,
            format!("{}: the sibling's work slows the loop", busy.join("; ")),
            "isolate the sibling too (isolcpus=...), or turn SMT off (nosmt, or echo off > /sys/devices/system/cpu/smt/control)",
        )
    }
}

// 16. RT_GROUP_SCHED: a unit's cgroup gets no real-time runtime by default.
fn rt_group_sched(p: &Probe, kconfig: &str) -> Verdict {
    let cgroup = p.exists("sys/fs/cgroup/cpu.rt_runtime_us")
        || p.exists("sys/fs/cgroup/cpu/cpu.rt_runtime_us");
    if kconfig.contains("CONFIG_RT_GROUP_SCHED=y") || cgroup {
        v(
            "RT_GROUP_SCHED",
            Status::Warn,
            "enabled: a systemd service's cgroup has no real-time runtime, so SCHED_FIFO is refused in the unit",
            "give the units' slice real-time runtime (cpu.rt_runtime_us), or use a kernel without CONFIG_RT_GROUP_SCHED",
        )
    } else if kconfig.is_empty() {
        v(
            "RT_GROUP_SCHED",
            Status::Pass,
            "no kernel config to read; no cpu.rt_runtime_us in the cgroup tree",
            "",
        )
    } else {
        v("RT_GROUP_SCHED", Status::Pass, "not enabled", "")
    }
}

// 17. The NMI watchdog interrupts every core periodically.
fn nmi_watchdog(p: &Probe) -> Verdict {
    match p.read("proc/sys/kernel/nmi_watchdog").as_deref() {
        Some("1") => v(
            "nmi_watchdog",
            Status::Warn,
            "enabled: a periodic NMI (a perf counter) on the real-time cores",
            "boot with nmi_watchdog=0, or sysctl kernel.nmi_watchdog=0",
        ),
        Some(x) => v("nmi_watchdog", Status::Pass, format!("{x} (off)"), ""),
        None => v("nmi_watchdog", Status::Pass, "absent", ""),
    }
}

/// Shared memory the loop's iceoryx2 services need, measured with `du -sb
/// /dev/shm` during a run with the observer (4 services, subscriber buffers of 4096 samples).
pub const SHM_NEEDED_BYTES: u64 = 16 << 20;

fn shm_verdict(p: &Probe) -> Verdict {
    if !p.exists("dev/shm") {
        return v(
            "/dev/shm",
            Status::Fail,
            "absent: iceoryx2 cannot create its shared memory",
            "mount a tmpfs on /dev/shm (containers: --ipc=host or --shm-size=64m)",
        );
    }
    let size_from_mounts = p.read("proc/mounts").and_then(|m| {
        m.lines()
            .find(|l| l.split_whitespace().nth(1) == Some("/dev/shm"))
            .and_then(|l| {
                l.split_whitespace().nth(3).and_then(|o| {
                    o.split(',')
                        .find_map(|x| x.strip_prefix("size=").map(str::to_string))
                })
            })
    });
    let free = loop_platform::fsutil::free_bytes(&p.path("dev/shm")).unwrap_or(0);
    let mounted_size = size_from_mounts.as_deref().and_then(parse_size);
    let avail = mounted_size.map(|m| m.min(free)).unwrap_or(free);
    if avail >= SHM_NEEDED_BYTES {
        v(
            "/dev/shm",
            Status::Pass,
            format!(
                "{} MiB free, the loop needs about {} MiB",
                avail >> 20,
                SHM_NEEDED_BYTES >> 20
            ),
            "",
        )
    } else {
        v(
            "/dev/shm",
            Status::Fail,
            format!(
                "{} MiB available, the loop needs about {} MiB",
                avail >> 20,
                SHM_NEEDED_BYTES >> 20
            ),
            "mount -o remount,size=64m /dev/shm (containers: --shm-size=64m or --ipc=host)",
        )
    }
}

/// Parses tmpfs sizes (`65536k`, `64m`, `1g`, bytes).
pub fn parse_size(s: &str) -> Option<u64> {
    let (num, mul) = match s.chars().last()? {
        'k' | 'K' => (&s[..s.len() - 1], 1u64 << 10),
        'm' | 'M' => (&s[..s.len() - 1], 1 << 20),
        'g' | 'G' => (&s[..s.len() - 1], 1 << 30),
        _ => (s, 1),
    };
    num.parse::<u64>().ok().map(|n| n * mul)
}

/// Runs `bench doctor`; exit 1 when any check fails.
pub fn run(args: &DoctorArgs) -> anyhow::Result<u8> {
    let cfg = args.config.load(&[])?;
    let verdicts = diagnose(&args.root, &cfg);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&verdicts)?);
    } else {
        println!("bench doctor: real-time readiness for plant cpu {}, controller cpu {}, priorities {}/{}", cfg.rt.plant_cpu, cfg.rt.controller_cpu, cfg.rt.plant_priority, cfg.rt.controller_priority);
        for x in &verdicts {
            let tag = match x.status {
                Status::Pass => "pass",
                Status::Warn => "WARN",
                Status::Fail => "FAIL",
                Status::NotApplicable => "n/a",
            };
            println!("{tag:<5} {:<24} {}", x.check, x.found);
            if !x.fix.is_empty() {
                println!("      {:<24} fix: {}", "", x.fix);
            }
        }
        let count = |s| verdicts.iter().filter(|x| x.status == s).count();
        println!(
            "{} pass, {} warn, {} fail, {} not applicable",
            count(Status::Pass),
            count(Status::Warn),
            count(Status::Fail),
            count(Status::NotApplicable)
        );
    }
    Ok(if verdicts.iter().any(|x| x.status == Status::Fail) {
        1
    } else {
        0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fake root with /proc, /sys, /dev and /boot files.
    struct Fake(PathBuf);

    impl Fake {
        fn new(name: &str) -> Fake {
            let d = std::env::temp_dir().join(format!("doctor-{}-{name}", std::process::id()));
            let _ = std::fs::remove_dir_all(&d);
            std::fs::create_dir_all(d.join("dev/shm")).unwrap();
            Fake(d)
        }
        fn put(&self, rel: &str, text: &str) -> &Fake {
            let p = self.0.join(rel);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
            self
        }
        fn limits(&self, rtprio: &str, memlock: &str) -> &Fake {
            self.put(
                "proc/self/limits",
                &format!(
                    "Limit                     Soft Limit           Hard Limit           Units\nMax locked memory         {memlock}              {memlock}              bytes\nMax realtime priority     {rtprio}                    {rtprio}                    \n"
                ),
            )
        }
        fn common(&self) -> &Fake {
            self.put("proc/sys/kernel/sched_rt_runtime_us", "950000")
                .put("proc/sys/kernel/sched_rt_period_us", "1000000")
                .put(
                    "proc/mounts",
                    "tmpfs /dev/shm tmpfs rw,nosuid,nodev,size=65536k 0 0\n",
                )
        }
        fn verdicts(&self) -> Vec<Verdict> {
            diagnose(&self.0, &Config::default())
        }
    }

    fn status(vs: &[Verdict], check: &str) -> Status {
        vs.iter()
            .find(|v| v.check == check)
            .unwrap_or_else(|| panic!("no check {check}"))
            .status
    }

    #[test]
    fn preempt_rt_box_with_isolated_core_passes_everything() {
        let f = Fake::new("rt");
        f.common()
            .put(
                "proc/version",
                "Linux version 6.6.15-rt22 (gcc) #1 SMP PREEMPT_RT Mon Jan 1 00:00:00 UTC 2024",
            )
            .put("sys/kernel/realtime", "1")
            .put(
                "proc/cmdline",
                "BOOT_IMAGE=/vmlinuz isolcpus=1 nohz_full=1 rcu_nocbs=1 quiet",
            )
            .put(
                "sys/devices/system/cpu/cpu1/cpufreq/scaling_governor",
                "performance",
            )
            .limits("99", "unlimited")
            .put(
                "proc/self/status",
                "Name: bench\nCapEff:\t0000000000000000\n",
            )
            .put("proc/sys/kernel/timer_migration", "0")
            .put("proc/irq/0/smp_affinity_list", "0")
            .put("proc/irq/24/smp_affinity_list", "0")
            .put(
                "sys/kernel/mm/transparent_hugepage/enabled",
                "always madvise [never]",
            )
            .put(
                "sys/devices/system/clocksource/clocksource0/current_clocksource",
                "tsc",
            )
            .put("proc/cpuinfo", "processor : 0\nflags : fpu tsc sse2\n")
            .put("sys/class/dmi/id/sys_vendor", "Advantech")
            .put("dev/cpu_dma_latency", "")
            .put(
                "etc/passwd",
                "puma-ilc:x:990:990::/var/lib/puma-ilc:/usr/sbin/nologin\n",
            )
            .put("etc/group", "puma-ilc:x:990:\n");
        let dma = f.0.join("dev/cpu_dma_latency");
        std::os::unix::fs::chown(&dma, None, Some(990)).unwrap();
        std::fs::set_permissions(&dma, std::os::unix::fs::PermissionsExt::from_mode(0o660))
            .unwrap();
        let vs = f.verdicts();
        for v in &vs {
            assert_eq!(v.status, Status::Pass, "{v:?}");
            assert!(v.fix.is_empty());
        }
        assert_eq!(vs.len(), 21, "every check ran");
    }

    #[test]
    fn stock_desktop_gets_warnings_and_a_failure_with_fixes() {
        let f = Fake::new("desktop");
        f.common()
            .put("proc/version", "Linux version 6.1.0-18-amd64 (debian-kernel) #1 SMP PREEMPT_DYNAMIC Debian 6.1.76-1")
            .put("proc/cmdline", "BOOT_IMAGE=/vmlinuz root=/dev/sda1 quiet splash")
            .put("sys/devices/system/cpu/cpu1/cpufreq/scaling_governor", "powersave")
            .limits("0", "8388608")
            .put("proc/self/status", "CapEff:\t0000000000000000\n")
            .put("proc/sys/kernel/timer_migration", "1")
            .put("proc/1234/comm", "irqbalance\n")
            .put("proc/irq/5/smp_affinity_list", "0-3")
            .put("sys/kernel/mm/transparent_hugepage/enabled", "[always] madvise never")
            .put("sys/devices/system/clocksource/clocksource0/current_clocksource", "hpet")
            .put("proc/cpuinfo", "flags : fpu tsc\n");
        let vs = f.verdicts();
        assert_eq!(status(&vs, "kernel preemption"), Status::Warn);
        assert_eq!(status(&vs, "isolcpus"), Status::Warn);
        assert_eq!(status(&vs, "nohz_full"), Status::Warn);
        assert_eq!(status(&vs, "rcu_nocbs"), Status::Warn);
        assert_eq!(status(&vs, "cpu frequency governor"), Status::Warn);
        assert_eq!(status(&vs, "RLIMIT_RTPRIO"), Status::Fail);
        assert_eq!(status(&vs, "RLIMIT_MEMLOCK"), Status::Warn);
        assert_eq!(status(&vs, "timer_migration"), Status::Warn);
        assert_eq!(status(&vs, "irqbalance"), Status::Warn);
        assert_eq!(status(&vs, "irq affinity"), Status::Warn);
        assert_eq!(status(&vs, "transparent huge pages"), Status::Warn);
        assert_eq!(status(&vs, "clocksource"), Status::Warn);
        assert_eq!(status(&vs, "virtual machine"), Status::Pass);
        assert_eq!(status(&vs, "/dev/cpu_dma_latency"), Status::Warn);
        for v in vs.iter().filter(|v| v.status != Status::Pass) {
            assert!(!v.fix.is_empty(), "{v:?} has a fix");
        }
        assert!(vs
            .iter()
            .find(|v| v.check == "isolcpus")
            .unwrap()
            .fix
            .contains("isolcpus=1 nohz_full=1 rcu_nocbs=1"));
    }

    #[test]
    fn vm_like_this_one() {
        let f = Fake::new("vm");
        f.common()
            .put(
                "proc/version",
                "Linux version 6.18.44-fc-v1607 (root@vm) #1 SMP PREEMPT_DYNAMIC @0",
            )
            .put("proc/cmdline", "console=ttyS0 quiet reboot=k panic=1")
            .limits("0", "8388608")
            .put("proc/self/status", "CapEff:\t000001ffffffffff\n")
            .put(
                "sys/kernel/mm/transparent_hugepage/enabled",
                "always [madvise] never",
            )
            .put(
                "sys/devices/system/clocksource/clocksource0/current_clocksource",
                "kvm-clock",
            )
            .put("proc/cpuinfo", "flags : fpu tsc hypervisor\n")
            .put("dev/cpu_dma_latency", "");
        let vs = f.verdicts();
        assert_eq!(status(&vs, "virtual machine"), Status::Warn);
        assert_eq!(status(&vs, "kernel preemption"), Status::Warn);
        assert_eq!(
            status(&vs, "RLIMIT_RTPRIO"),
            Status::Pass,
            "root holds CAP_SYS_NICE"
        );
        assert_eq!(
            status(&vs, "RLIMIT_MEMLOCK"),
            Status::Pass,
            "root holds CAP_IPC_LOCK"
        );
        assert_eq!(
            status(&vs, "cpu frequency governor"),
            Status::Pass,
            "no cpufreq in a VM"
        );
        assert_eq!(status(&vs, "clocksource"), Status::Pass);
        assert_eq!(
            status(&vs, "timer_migration"),
            Status::Pass,
            "absent on this kernel"
        );
        assert_eq!(status(&vs, "/dev/shm"), Status::Pass);
    }

    #[test]
    fn isolated_cores_with_interrupts_left_on_them() {
        let f = Fake::new("iso");
        f.common()
            .put(
                "proc/version",
                "Linux version 6.1.0-rt-amd64 #1 SMP PREEMPT_RT Debian",
            )
            .put(
                "proc/cmdline",
                "isolcpus=domain,managed_irq,1 nohz_full=1 rcu_nocbs=1",
            )
            .put("proc/irq/11/smp_affinity_list", "0-1")
            .put("proc/irq/12/smp_affinity_list", "0");
        let vs = f.verdicts();
        assert_eq!(
            status(&vs, "isolcpus"),
            Status::Pass,
            "flags before the list are understood"
        );
        assert_eq!(status(&vs, "nohz_full"), Status::Pass);
        let irq = vs.iter().find(|v| v.check == "irq affinity").unwrap();
        assert_eq!(irq.status, Status::Warn);
        assert!(
            irq.found.contains("irq 11") && !irq.found.contains("12"),
            "{irq:?}"
        );
    }

    #[test]
    fn small_or_missing_shm_fails() {
        let f = Fake::new("shm");
        f.put("proc/mounts", "tmpfs /dev/shm tmpfs rw,size=4m 0 0\n");
        assert_eq!(status(&f.verdicts(), "/dev/shm"), Status::Fail);
        std::fs::remove_dir_all(f.0.join("dev/shm")).unwrap();
        assert_eq!(status(&f.verdicts(), "/dev/shm"), Status::Fail);
    }

    #[test]
    fn service_checks_pass_on_a_provisioned_box_and_warn_with_fixes_otherwise() {
        let f = Fake::new("svc-ok");
        f.common()
            .put("etc/passwd", "root:x:0:0::/root:/bin/sh\npuma-ilc:x:990:990::/var/lib/puma-ilc:/usr/sbin/nologin\n")
            .put("etc/group", "root:x:0:\npuma-ilc:x:990:\n")
            .put("dev/cpu_dma_latency", "")
            .put("sys/devices/system/cpu/cpu1/topology/thread_siblings_list", "1,3")
            .put("sys/devices/system/cpu/isolated", "1,3")
            .put("proc/sys/kernel/nmi_watchdog", "0");
        let dma = f.0.join("dev/cpu_dma_latency");
        std::os::unix::fs::chown(&dma, None, Some(990)).unwrap();
        std::fs::set_permissions(&dma, std::os::unix::fs::PermissionsExt::from_mode(0o660))
            .unwrap();
        let vs = f.verdicts();
        for c in [
            "service user",
            "service dma-latency",
            "SMT sibling",
            "RT_GROUP_SCHED",
            "nmi_watchdog",
        ] {
            assert_eq!(status(&vs, c), Status::Pass, "{c}: {vs:#?}");
        }
        let f = Fake::new("svc-bad");
        f.common()
            .put("etc/passwd", "root:x:0:0::/root:/bin/sh\n")
            .put("etc/group", "root:x:0:\n")
            .put("dev/cpu_dma_latency", "")
            .put(
                "sys/devices/system/cpu/cpu1/topology/thread_siblings_list",
                "1,3",
            )
            .put("sys/devices/system/cpu/isolated", "1")
            .put("sys/fs/cgroup/cpu.rt_runtime_us", "0")
            .put("proc/sys/kernel/nmi_watchdog", "1");
        let vs = f.verdicts();
        for (c, says) in [
            ("service user", "no user puma-ilc"),
            ("service dma-latency", "cannot hold it at 0"),
            ("SMT sibling", "cpu 1 shares its core with cpu 3"),
            ("RT_GROUP_SCHED", "SCHED_FIFO is refused"),
            ("nmi_watchdog", "enabled"),
        ] {
            let x = vs.iter().find(|x| x.check == c).unwrap();
            assert_eq!(x.status, Status::Warn, "{x:?}");
            assert!(x.found.contains(says) && !x.fix.is_empty(), "{x:?}");
        }
    }

    /// A Raspberry Pi 4 with Raspberry Pi OS: aarch64, a device tree, no DMI,
    /// no x86 CPU flags, no /dev/cpu_dma_latency.
    fn raspberry_pi(f: &Fake) -> &Fake {
        f.common()
            .put("proc/sys/kernel/arch", "aarch64")
            .put(
                "proc/version",
                "Linux version 6.6.31+rpt-rpi-v8 (serge@raspberrypi.com) #1 SMP PREEMPT Debian 1:6.6.31-1+rpt1",
            )
            .put(
                "proc/cpuinfo",
                "processor\t: 0\nBogoMIPS\t: 108.00\nFeatures\t: fp asimd evtstrm crc32 cpuid\nCPU implementer\t: 0x41\nCPU part\t: 0xd08\n\nModel\t\t: Raspberry Pi 4 Model B Rev 1.4\n",
            )
            .put("proc/device-tree/model", "Raspberry Pi 4 Model B Rev 1.4\0")
            .put(
                "sys/devices/system/clocksource/clocksource0/current_clocksource",
                "arch_sys_counter",
            )
            .put("proc/cmdline", "console=serial0,115200 isolcpus=1 nohz_full=1 rcu_nocbs=1")
            .limits("99", "unlimited")
            .put("proc/self/status", "CapEff:\t0000000000000000\n")
    }

    #[test]
    fn an_arm_board_gets_arm_verdicts_and_arm_fixes() {
        let f = Fake::new("rpi4");
        let vs = raspberry_pi(&f).verdicts();
        assert_eq!(vs.len(), 21, "every check ran");
        let vm = vs.iter().find(|v| v.check == "virtual machine").unwrap();
        assert_eq!(vm.status, Status::Pass, "{vm:?}");
        assert_eq!(vm.found, "bare metal (Raspberry Pi 4 Model B Rev 1.4)");
        assert_eq!(status(&vs, "clocksource"), Status::Pass);
        assert!(vs.iter().all(|v| v.status != Status::Fail), "{vs:#?}");
        let fixes: Vec<&str> = vs.iter().map(|v| v.fix.as_str()).collect();
        let preempt = vs.iter().find(|v| v.check == "kernel preemption").unwrap();
        assert!(preempt.fix.contains("linux-image-rt-arm64"), "{preempt:?}");
        let dma = vs
            .iter()
            .find(|v| v.check == "/dev/cpu_dma_latency")
            .unwrap();
        assert!(dma.fix.contains("cpuidle.off=1"), "{dma:?}");
        for x86_only in ["amd64", "intel_idle", "processor.max_cstate"] {
            assert!(
                fixes.iter().all(|fix| !fix.contains(x86_only)),
                "{x86_only} offered on an ARM board: {fixes:#?}"
            );
        }
    }

    fn verdict(f: &Fake, check: &str) -> Verdict {
        let vs = f.verdicts();
        vs.into_iter()
            .find(|v| v.check == check)
            .unwrap_or_else(|| panic!("no check {check}"))
    }

    #[test]
    fn an_arm_guest_is_a_virtual_machine_and_a_bare_soc_cannot_tell() {
        let f = Fake::new("arm-guest");
        raspberry_pi(&f).put("proc/device-tree/hypervisor/compatible", "xen,xen");
        let vm = verdict(&f, "virtual machine");
        assert_eq!(
            (vm.status, vm.found.as_str()),
            (Status::Warn, "yes (hypervisor node)")
        );
        let f = Fake::new("arm-virt");
        raspberry_pi(&f).put("proc/device-tree/model", "linux,dummy-virt");
        let vm = verdict(&f, "virtual machine");
        assert_eq!(vm.status, Status::Warn, "qemu's virt board: {vm:?}");
        let f = Fake::new("arm-bare");
        raspberry_pi(&f);
        std::fs::remove_dir_all(f.0.join("proc/device-tree")).unwrap();
        let vm = verdict(&f, "virtual machine");
        assert_eq!(vm.status, Status::NotApplicable, "{vm:?}");
        assert!(vm.found.contains("x86-only") && vm.fix.is_empty(), "{vm:?}");
        let json = serde_json::to_string(&vm).unwrap();
        assert!(json.contains(r#""status":"n/a""#), "{json}");
    }

    #[test]
    fn the_architecture_comes_from_the_files_not_the_build() {
        let probe = |files: &[(&str, &str)]| {
            let f = Fake::new(&format!("arch-{}", files.len()));
            for (rel, text) in files {
                f.put(rel, text);
            }
            Arch::of(&Probe { root: &f.0 })
        };
        assert_eq!(probe(&[("proc/sys/kernel/arch", "aarch64")]), Arch::Aarch64);
        assert_eq!(
            probe(&[("proc/sys/kernel/arch", "x86_64"), ("x", "")]),
            Arch::X86_64
        );
        assert_eq!(
            probe(&[
                ("proc/cpuinfo", "CPU implementer\t: 0x41\n"),
                ("x", ""),
                ("y", "")
            ]),
            Arch::Aarch64
        );
        assert_eq!(
            probe(&[
                ("proc/cpuinfo", "vendor_id : AuthenticAMD\nflags : fpu\n"),
                ("a", ""),
                ("b", ""),
                ("c", "")
            ]),
            Arch::X86_64
        );
    }

    #[test]
    fn cpu_lists_and_sizes() {
        assert_eq!(parse_cpu_list("0,2-4,7"), vec![0, 2, 3, 4, 7]);
        assert_eq!(parse_cpu_list(""), Vec::<usize>::new());
        assert_eq!(parse_size("65536k"), Some(64 << 20));
        assert_eq!(parse_size("1g"), Some(1 << 30));
    }
}
