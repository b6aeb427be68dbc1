//! The machine's cores, as the kernel lists them: what the configuration's
//! core rules ([`loop_core::config::RtConfig::check_cores`]) and the
//! housekeeping threads' placement are decided against.

use loop_core::config::{parse_cpu_list, ConfigError, RtConfig};
use loop_core::Config;

/// The online cores (`/sys/devices/system/cpu/online`; when it cannot be
/// read, `0..available()`).
pub fn online() -> Vec<usize> {
    std::fs::read_to_string("/sys/devices/system/cpu/online")
        .ok()
        .and_then(|t| parse_cpu_list(&t))
        .unwrap_or_else(|| (0..available()).collect())
}

/// Number of cores this process could be pinned to.
pub fn available() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// Refuses a configuration that names a core this machine does not have
/// online: the error names the key, the value and the online cores.
pub fn check(cfg: &Config) -> Result<(), ConfigError> {
    cfg.rt.check_cores(&online())
}

/// The cores of the non-real-time threads on this machine
/// ([`RtConfig::housekeeping_among`] its online cores).
pub fn housekeeping(rt: &RtConfig) -> Vec<usize> {
    rt.housekeeping_among(&online())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_machine_has_core_0_online_and_the_default_pins_are_checked() {
        let cores = online();
        assert!(cores.contains(&0), "{cores:?}");
        assert!(available() >= 1);
        let far = Config::load(None, &["rt.plant-cpu=4095".into()]).unwrap();
        let e = check(&far).unwrap_err().to_string();
        assert!(
            e.contains("`rt.plant-cpu` = 4095") && e.contains("online cores:"),
            "{e}"
        );
        let hk = housekeeping(&far.rt);
        assert!(
            !hk.is_empty() && hk.iter().all(|c| cores.contains(c)),
            "{hk:?}"
        );
    }
}
