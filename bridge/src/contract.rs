//! The loop contract across the network (its joint count and robot among
//! the rest): the plant-side bridge answers it on a queryable, the controller-side bridge compares it with its own
//! before it offers the loop's services to the controller.

/// The contract of `cfg` as text, one `key=value` per line.
pub fn encode(cfg: &loop_core::Config) -> String {
    loop_transport::contract(cfg, joints(cfg))
        .into_iter()
        .map(|(k, v)| format!("{k}={v}\n"))
        .collect()
}

/// Every difference between the plant side's contract text and `cfg`'s,
/// as `key: the plant's side has X, this side has Y`; empty when they agree.
pub fn differences(theirs: &str, cfg: &loop_core::Config) -> Vec<String> {
    let lookup = |key: &str| {
        theirs
            .lines()
            .filter_map(|l| l.split_once('='))
            .find(|(k, _)| *k == key)
            .map(|(_, v)| v.to_string())
    };
    loop_transport::contract(cfg, joints(cfg))
        .into_iter()
        .filter_map(|(k, mine)| match lookup(k) {
            Some(t) if t == mine => None,
            Some(t) => Some(format!(
                "{k}: the plant's side has {t}, this side has {mine}"
            )),
            None => Some(format!(
                "{k}: the plant's side does not say, this side has {mine}"
            )),
        })
        .collect()
}

/// How long a starting plant-side bridge asks whether its contract key is
/// served already.
pub const SERVED_QUERY: std::time::Duration = std::time::Duration::from_millis(300);

/// Refuses `key` when another plant-side bridge answers it already: two
/// loops under one key prefix and services prefix (through one router, or
/// one peer reaching both) would take each other's samples.
pub fn refuse_if_served(session: &zenoh::Session, key: &str) -> Result<(), crate::BridgeError> {
    use zenoh::Wait;
    let replies = session
        .get(key)
        .timeout(SERVED_QUERY)
        .wait()
        .map_err(crate::BridgeError::zenoh("query the loop contract"))?;
    while let Ok(reply) = replies.recv() {
        if reply.result().is_ok() {
            return Err(crate::BridgeError::ContractServedElsewhere { key: key.into() });
        }
    }
    Ok(())
}

/// The robot's joint count; an unreadable robot's is 0, which no peer
/// shares (its `robot` line then says why).
fn joints(cfg: &loop_core::Config) -> usize {
    crate::joints(cfg).unwrap_or(0)
}

#[cfg(test)]
mod served_tests {
    use zenoh::Wait;

    #[test]
    fn a_second_plant_side_of_the_same_prefixes_is_refused_by_its_key() {
        let (first, second) = crate::forward::tests::peers();
        let key = "loop0/xhost/v2/contract";
        let _queryable = first
            .declare_queryable(key)
            .callback(move |q| {
                let _ = q.reply(key, "trials=3\n").wait();
            })
            .wait()
            .unwrap();
        // The peers meet within a moment; until then nobody answers.
        let start = std::time::Instant::now();
        let refused = loop {
            match super::refuse_if_served(&second, key) {
                Err(e) => break e.to_string(),
                Ok(()) if start.elapsed().as_secs() < 10 => continue,
                Ok(()) => panic!("the served key was never refused"),
            }
        };
        assert!(
            refused.contains(key) && refused.contains("bridge.key-prefix"),
            "{refused}"
        );
        // Another loop's key is free.
        super::refuse_if_served(&second, "loop1/xhost/v2/contract").unwrap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_contracts_agree_and_each_difference_is_named() {
        let a = loop_core::Config::default();
        assert!(differences(&encode(&a), &a).is_empty());
        let b = loop_core::Config::load(
            None,
            &[
                "task.trials=5".into(),
                "task.period-us=500".into(),
                "plant.deadline-us=500".into(),
            ],
        )
        .unwrap();
        let d = differences(&encode(&a), &b);
        assert_eq!(d.len(), 3, "period, ticks per trial, trials: {d:?}");
        assert!(d
            .iter()
            .any(|l| l == "trials: the plant's side has 40, this side has 5"));
        assert!(differences("", &a)[0].contains("does not say"));
    }

    #[test]
    fn a_controller_host_of_another_robot_is_refused_with_both_robots_named() {
        let robot = |name: &str| {
            let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../robots")
                .join(name)
                .join("robot.toml");
            loop_core::Config::load(Some(&file), &[]).unwrap_or_else(|e| panic!("{name}: {e}"))
        };
        let (puma, ur5, pendulum) = (robot("puma560-3"), robot("ur5"), robot("double-pendulum"));
        assert!(encode(&ur5).contains("joints=6\n"), "{}", encode(&ur5));
        assert!(differences(&encode(&ur5), &ur5).is_empty());
        let d = differences(&encode(&puma), &pendulum);
        assert!(
            d.iter()
                .any(|l| l == "joints: the plant's side has 3, this side has 2"),
            "{d:?}"
        );
        let named = d
            .iter()
            .find(|l| l.starts_with("robot: "))
            .unwrap_or_else(|| panic!("the robots differ: {d:?}"));
        let (theirs, mine) = (
            puma.robot.read().unwrap().identity(),
            pendulum.robot.read().unwrap().identity(),
        );
        assert!(named.contains(&theirs) && named.contains(&mine), "{named}");
    }
}

#[cfg(test)]
mod deployment_tests {
    use super::*;
    use std::path::Path;

    /// A deployment file, with its certificate paths pointed at a file that
    /// exists here (the real ones live on the hosts).
    fn load(name: &str) -> loop_core::Config {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let any = root.join("Cargo.toml").display().to_string();
        let sets: Vec<String> = ["tls-ca", "tls-cert", "tls-key"]
            .iter()
            .map(|k| format!("bridge.{k}={any:?}"))
            .collect();
        let path = root.join("deploy/config/cross-host").join(name);
        loop_core::Config::load(Some(&path), &sets).unwrap_or_else(|e| panic!("{name}: {e}"))
    }

    #[test]
    fn the_deployment_pair_agrees_and_its_endpoints_meet_over_tls() {
        let (p, c) = (load("plant-host.toml"), load("controller-host.toml"));
        assert!(
            differences(&encode(&p), &c).is_empty(),
            "same loop on both hosts"
        );
        assert_eq!(
            p.bridge.listen, c.bridge.connect,
            "the controller's host dials the plant's"
        );
        assert!(
            p.bridge.uses_tls() && c.bridge.uses_tls() && !p.bridge.insecure && !c.bridge.insecure
        );
        assert!(p.bridge.check_reachable().is_ok() && c.bridge.check_reachable().is_ok());
        assert_eq!(p.bridge.key_prefix, c.bridge.key_prefix);
        assert_eq!(p.services.prefix, c.services.prefix);
    }
}
