//! The iceoryx2 plumbing of one loop, in one place: nodes (with dead-node
//! cleanup), the four services and their ports, and the loop contract that
//! both peers must agree on before the clock starts.

#![deny(missing_docs)]
// One test names the wire types through an unsafe trait function;
// nothing else here is unsafe.
#![deny(unsafe_code)]

pub mod process;

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeSet, AttributeSpecifier};
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError,
};
use iceoryx2::service::port_factory::{event as ev, publish_subscribe as ps};
use loop_core::wire::{JointState, TelemetrySnapshot, TorqueCommand, WIRE_LAYOUT_VERSION};
use loop_core::Config;
use std::time::{Duration, Instant};

/// The iceoryx2 service type used everywhere (inter-process, shared memory).
pub type Svc = ipc::Service;

/// The names of the iceoryx2 services of one loop, derived from the prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// Publish-subscribe: plant → controller, `JointState`.
    pub state: String,
    /// Event: plant notifies a new state.
    pub state_event: String,
    /// Publish-subscribe: controller → plant, `TorqueCommand`.
    pub torque: String,
    /// Event: controller notifies a new torque.
    pub torque_event: String,
    /// Publish-subscribe: plant's housekeeping → watchers, `TelemetrySnapshot`.
    pub telemetry: String,
}

impl ServiceNames {
    /// Service names for a prefix; the wire layout version is part of each.
    pub fn new(prefix: &str) -> Self {
        let base = format!("{prefix}/v{WIRE_LAYOUT_VERSION}");
        ServiceNames {
            state: format!("{base}/state"),
            state_event: format!("{base}/state/event"),
            torque: format!("{base}/torque"),
            torque_event: format!("{base}/torque/event"),
            telemetry: format!("{base}/telemetry"),
        }
    }
}

/// A failure of the IPC layer, with what the user should know.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// iceoryx2 refused an operation.
    #[error("iceoryx2: {what}: {detail}")]
    Iceoryx {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A plant already serves this prefix.
    #[error("a plant is already running on service prefix `{prefix}` (services exist and their owner is alive); stop it or choose another services.prefix")]
    PlantAlreadyRunning {
        /// The prefix.
        prefix: String,
    },
    /// A controller is already connected to this prefix.
    #[error("a controller is already connected on service prefix `{prefix}`; stop it or choose another services.prefix")]
    ControllerAlreadyRunning {
        /// The prefix.
        prefix: String,
    },
    /// No plant appeared within the wait.
    #[error("no plant on service prefix `{prefix}` after {waited_s:.1} s (start the plant first, or check services.prefix)")]
    NoPlant {
        /// The prefix.
        prefix: String,
        /// How long it waited.
        waited_s: f64,
    },
    /// The peers disagree on the loop contract.
    #[error("the plant on prefix `{prefix}` runs a different loop: {differences}; start both with the same configuration")]
    ContractMismatch {
        /// The prefix.
        prefix: String,
        /// `key: plant has X, controller has Y` list.
        differences: String,
    },
    /// A plant runs on this prefix with another wire layout version.
    #[error("the plant on prefix `{prefix}` speaks wire layout version {theirs}, this build speaks version {ours}; rebuild both from the same source")]
    WireVersionMismatch {
        /// The prefix.
        prefix: String,
        /// The plant's version.
        theirs: u32,
        /// Ours.
        ours: u32,
    },
    /// Interrupted by a stop signal while waiting.
    #[error("interrupted while waiting for the peer")]
    Interrupted,
    /// `services.iceoryx2-config` cannot be used.
    #[error("services.iceoryx2-config = {path:?}: {rule}")]
    Iceoryx2Config {
        /// The configured path.
        path: String,
        /// What is wrong with it.
        rule: String,
    },
    /// A watcher of another user than the loop's (see [`check_same_owner`]).
    #[error("the loop's iceoryx2 files under {path} belong to {owner} (uid {uid}), this process runs as uid {euid}: iceoryx2's publisher cannot reach another user's subscriber, so nothing would arrive. Run it as that user: sudo -u {owner} bench watch ...")]
    OtherUsersLoop {
        /// iceoryx2's root directory.
        path: String,
        /// Its owner's name (or uid).
        owner: String,
        /// Its owner's uid.
        uid: u32,
        /// This process's effective uid.
        euid: u32,
    },
    /// iceoryx2's root directory (or one below it) belongs to someone else
    /// and this user may not create files in it (typically: left by a root run).
    #[error("iceoryx2's directory {path} belongs to {owner} (uid {uid}) with mode {mode:04o}, and this user (uid {euid}) cannot create files in it. Fix: run as {owner}; or, when no loop runs, remove it (sudo rm -rf {path}); or give this user a root of its own with services.iceoryx2-config (deploy/config/iceoryx2.toml puts it under /run/puma-ilc)")]
    RootNotWritable {
        /// The directory.
        path: String,
        /// Its owner's name (or uid).
        owner: String,
        /// Its owner's uid.
        uid: u32,
        /// Its permission bits.
        mode: u32,
        /// This process's effective uid.
        euid: u32,
    },
}

fn iox<E: std::fmt::Debug>(what: &str) -> impl FnOnce(E) -> IpcError + '_ {
    move |e| IpcError::Iceoryx {
        what: what.to_string(),
        detail: format!("{e:?}"),
    }
}

/// Silences iceoryx2's console logger below warnings (override with IOX2_LOG_LEVEL).
pub fn init_logging() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// The iceoryx2 configuration of this process: `services.iceoryx2-config`
/// when set (installed as iceoryx2's global configuration, so every later
/// iceoryx2 call uses it too), else iceoryx2's own lookup.
pub fn iceoryx2_config(
    services: &loop_core::config::ServicesConfig,
) -> Result<&'static iceoryx2::config::Config, IpcError> {
    use iceoryx2::config::ConfigCreationError as E;
    init_logging();
    let path = &services.iceoryx2_config;
    if path.is_empty() {
        return Ok(iceoryx2::config::Config::global_config());
    }
    let bad = |rule: &str| IpcError::Iceoryx2Config {
        path: path.clone(),
        rule: rule.to_string(),
    };
    let file = iceoryx2_bb_system_types::file_path::FilePath::new(path.as_bytes())
        .map_err(|_| bad("not a valid file path for iceoryx2"))?;
    iceoryx2::config::Config::setup_global_config_from_file(&file).map_err(|e| match e {
        E::ConfigFileDoesNotExist => bad("the file does not exist"),
        E::InsufficientPermissions => bad("this user may not read the file"),
        E::UnableToDeserializeContents => bad("not a valid iceoryx2 configuration (TOML)"),
        E::FailedToReadConfigFileContents | E::UnableToOpenConfigFile => {
            bad("the file cannot be read")
        }
    })
}

/// Refuses, with the fix, an iceoryx2 directory this user cannot create
/// files in (iceoryx2 itself says only `InternalError`).
pub fn check_root_access(config: &iceoryx2::config::Config) -> Result<(), IpcError> {
    use std::os::unix::fs::MetadataExt;
    let g = &config.global;
    for dir in [*g.root_path(), g.node_dir(), g.service_dir()] {
        // A directory iceoryx2 has yet to create: its nearest existing parent
        // must let this user create it.
        let mut path = std::path::PathBuf::from(dir.to_string());
        while !path.exists() {
            match path.parent() {
                Some(p) => path = p.to_path_buf(),
                None => break,
            }
        }
        let path = path.display().to_string();
        let Ok(meta) = std::fs::metadata(&path) else {
            continue;
        };
        use rustix::fs::{access, Access};
        if access(path.as_str(), Access::WRITE_OK | Access::EXEC_OK).is_ok() {
            continue;
        }
        return Err(IpcError::RootNotWritable {
            owner: loop_platform::sys::user_name(meta.uid())
                .unwrap_or_else(|| meta.uid().to_string()),
            uid: meta.uid(),
            mode: meta.mode() & 0o7777,
            euid: rustix::process::geteuid().as_raw(),
            path,
        });
    }
    Ok(())
}

/// Refuses to watch a loop whose iceoryx2 files belong to another user:
/// its publisher could not reach this process's buffers, so a watcher would
/// attach without error and never receive a sample.
pub fn check_same_owner(services: &loop_core::config::ServicesConfig) -> Result<(), IpcError> {
    use std::os::unix::fs::MetadataExt;
    let config = iceoryx2_config(services)?;
    let root = config.global.root_path().to_string();
    let Ok(meta) = std::fs::metadata(&root) else {
        return Ok(()); // no loop has run under this root yet
    };
    let euid = rustix::process::geteuid().as_raw();
    if meta.uid() == euid {
        return Ok(());
    }
    Err(IpcError::OtherUsersLoop {
        owner: loop_platform::sys::user_name(meta.uid()).unwrap_or_else(|| meta.uid().to_string()),
        uid: meta.uid(),
        euid,
        path: root,
    })
}

/// Creates a node named `{prefix}-{role}` with signal handling left to us,
/// after removing the resources of dead nodes (a killed peer's leftovers).
/// Returns the node and how many dead nodes were cleaned.
pub fn create_node(
    services: &loop_core::config::ServicesConfig,
    role: &str,
) -> Result<(Node<Svc>, usize), IpcError> {
    let config = iceoryx2_config(services)?;
    check_root_access(config)?;
    let name = format!("{}-{role}", services.prefix);
    let node = NodeBuilder::new()
        .config(config)
        .name(&NodeName::new(&name).map_err(iox("node name"))?)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(iox("create node"))?;
    let cleaned = node.try_cleanup_dead_nodes();
    Ok((node, cleaned.cleanups as usize))
}

/// Names of the nodes of one loop whose process is alive or dead (for tests and cleanup checks).
pub fn nodes_with_prefix(prefix: &str) -> Vec<(String, bool)> {
    init_logging();
    let mut out = Vec::new();
    let _ = Node::<Svc>::list(iceoryx2::config::Config::global_config(), |state| {
        let (name, alive) = match &state {
            NodeState::Alive(v) => (v.details().as_ref().map(|d| d.name().to_string()), true),
            NodeState::Dead(v) => (v.details().as_ref().map(|d| d.name().to_string()), false),
            _ => (None, false),
        };
        if let Some(n) = name {
            if n.starts_with(&format!("{prefix}-")) {
                out.push((n, alive));
            }
        }
        CallbackProgression::Continue
    });
    out
}

/// Wire layout versions other than ours that have a state service on this prefix.
pub fn other_wire_versions(prefix: &str) -> Vec<u32> {
    use iceoryx2::service::Service as _;
    let mut out = Vec::new();
    let head = format!("{prefix}/v");
    let _ = Svc::list(iceoryx2::config::Config::global_config(), |details| {
        let name = details.static_details.name().to_string();
        if let Some(rest) = name.strip_prefix(&head) {
            if let Some(v) = rest
                .strip_suffix("/state")
                .and_then(|v| v.parse::<u32>().ok())
            {
                if v != WIRE_LAYOUT_VERSION && !out.contains(&v) {
                    out.push(v);
                }
            }
        }
        CallbackProgression::Continue
    });
    out
}

/// The loop contract: what the plant publishes as service attributes and the
/// controller checks before it connects.
pub fn contract(cfg: &Config, joints: usize) -> Vec<(&'static str, String)> {
    vec![
        ("wire-layout-version", WIRE_LAYOUT_VERSION.to_string()),
        ("joints", joints.to_string()),
        ("robot", robot_identity(cfg)),
        ("period-ns", cfg.period_ns().to_string()),
        ("ticks-per-trial", cfg.ticks_per_trial().to_string()),
        ("trials", cfg.task.trials.to_string()),
    ]
}

/// The contract's name for the configuration's robot (validated, so readable).
fn robot_identity(cfg: &Config) -> String {
    match cfg.robot.read() {
        Ok(robot) => robot.identity(),
        Err(e) => format!("unreadable ({e})"),
    }
}

/// The attributes of the service `name`, read from the service list (for
/// a peer whose sample type differs from ours, which cannot open it).
fn listed_attributes(name: &str) -> Option<AttributeSet> {
    use iceoryx2::service::Service as _;
    let mut found = None;
    let _ = Svc::list(iceoryx2::config::Config::global_config(), |details| {
        if *details.static_details.name() == name {
            found = Some(details.static_details.attributes().clone());
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    found
}

fn specifier(cfg: &Config, joints: usize) -> Result<AttributeSpecifier, IpcError> {
    let mut spec = AttributeSpecifier::new();
    for (k, v) in contract(cfg, joints) {
        spec = spec
            .define(
                &k.try_into().map_err(iox("attribute key"))?,
                &v.as_str().try_into().map_err(iox("attribute value"))?,
            )
            .map_err(iox("define attribute"))?;
    }
    Ok(spec)
}

/// Compares the attributes of a service with our contract; lists every difference.
fn check_contract(
    prefix: &str,
    attrs: &AttributeSet,
    cfg: &Config,
    joints: usize,
) -> Result<(), IpcError> {
    let mut diffs = Vec::new();
    for (k, mine) in contract(cfg, joints) {
        let key = k.try_into().map_err(iox("attribute key"))?;
        let theirs = attrs.key_value(&key, 0).map(|v| v.to_string());
        match theirs {
            Some(t) if t == mine => {}
            Some(t) => diffs.push(format!("{k}: plant has {t}, controller has {mine}")),
            None => diffs.push(format!("{k}: plant does not say, controller has {mine}")),
        }
    }
    if diffs.is_empty() {
        Ok(())
    } else {
        Err(IpcError::ContractMismatch {
            prefix: prefix.into(),
            differences: diffs.join("; "),
        })
    }
}

/// Buffer of the observer's subscribers (samples): about 4 s at 1 kHz. When
/// the observer falls behind, the oldest samples are overwritten (safe
/// overflow): the publisher never waits.
pub const OBSERVER_BUFFER: usize = 4096;

/// The four services of a loop of `N` joints (their factories keep them alive).
pub struct LoopServices<const N: usize = 3> {
    /// `JointState` publish-subscribe.
    pub state: ps::PortFactory<Svc, JointState<N>, ()>,
    /// State event.
    pub state_event: ev::PortFactory<Svc>,
    /// `TorqueCommand` publish-subscribe.
    pub torque: ps::PortFactory<Svc, TorqueCommand<N>, ()>,
    /// Torque event.
    pub torque_event: ev::PortFactory<Svc>,
}

fn service_name(s: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(s).map_err(iox("service name"))
}

impl<const N: usize> LoopServices<N> {
    /// Creates the services (plant side), with the loop contract as attributes.
    /// Fails with [`IpcError::PlantAlreadyRunning`] when a live plant owns them.
    /// Services that outlived their plant (a controller still holds them,
    /// and `node`'s dead-node cleanup took the dead plant's ports) are
    /// taken over when their contract is this one: a plant, or the bridge
    /// that stands for it, restarted under a running controller.
    pub fn create(node: &Node<Svc>, cfg: &Config) -> Result<Self, IpcError> {
        match Self::create_new(node, cfg) {
            Err(IpcError::PlantAlreadyRunning { prefix }) => {
                let s = Self::open(node, cfg, Duration::ZERO, true)?;
                let publishers = s.state.dynamic_config().number_of_publishers();
                if publishers > 0 {
                    return Err(IpcError::PlantAlreadyRunning { prefix });
                }
                Ok(s)
            }
            r => r,
        }
    }

    /// [`LoopServices::create`] of services that do not exist yet.
    fn create_new(node: &Node<Svc>, cfg: &Config) -> Result<Self, IpcError> {
        let names = ServiceNames::new(&cfg.services.prefix);
        let spec = specifier(cfg, N)?;
        let prefix = cfg.services.prefix.as_str();
        // One publisher, a few subscribers (controller, observer), no history;
        // subscribers' buffers overflow safely (oldest overwritten): the
        // publisher never waits. `AlreadyExists`: a live plant owns them.
        fn pubsub<T: std::fmt::Debug + ZeroCopySend>(
            node: &Node<Svc>,
            name: &str,
            spec: &AttributeSpecifier,
            prefix: &str,
        ) -> Result<ps::PortFactory<Svc, T, ()>, IpcError> {
            node.service_builder(&service_name(name)?)
                .publish_subscribe::<T>()
                .max_publishers(1)
                .max_subscribers(4)
                .history_size(0)
                .subscriber_max_buffer_size(OBSERVER_BUFFER)
                .enable_safe_overflow(true)
                .create_with_attributes(spec)
                .map_err(|e| match e {
                    PublishSubscribeCreateError::AlreadyExists => IpcError::PlantAlreadyRunning {
                        prefix: prefix.into(),
                    },
                    e => iox::<_>("create publish-subscribe service")(e),
                })
        }
        fn event(
            node: &Node<Svc>,
            name: &str,
            listeners: usize,
            spec: &AttributeSpecifier,
            prefix: &str,
        ) -> Result<ev::PortFactory<Svc>, IpcError> {
            node.service_builder(&service_name(name)?)
                .event()
                .max_notifiers(1)
                .max_listeners(listeners)
                .create_with_attributes(spec)
                .map_err(|e| match e {
                    EventCreateError::AlreadyExists => IpcError::PlantAlreadyRunning {
                        prefix: prefix.into(),
                    },
                    e => iox::<_>("create event service")(e),
                })
        }
        let state = pubsub::<JointState<N>>(node, &names.state, &spec, prefix)?;
        let torque = pubsub::<TorqueCommand<N>>(node, &names.torque, &spec, prefix)?;
        let state_event = event(node, &names.state_event, 4, &spec, prefix)?;
        let torque_event = event(node, &names.torque_event, 2, &spec, prefix)?;
        Ok(LoopServices {
            state,
            state_event,
            torque,
            torque_event,
        })
    }

    /// Opens the services a plant created (controller and observer side),
    /// waiting up to `wait` for them to appear. With `cfg_check`, refuses a
    /// plant whose contract differs, naming every difference.
    pub fn open(
        node: &Node<Svc>,
        cfg: &Config,
        wait: Duration,
        check_contract_too: bool,
    ) -> Result<Self, IpcError> {
        let names = ServiceNames::new(&cfg.services.prefix);
        let prefix = &cfg.services.prefix;
        let start = Instant::now();
        let state = loop {
            match node
                .service_builder(&service_name(&names.state)?)
                .publish_subscribe::<JointState<N>>()
                .open()
            {
                Ok(s) => break s,
                // Not there yet: wait for it. Anything else is an answer.
                Err(PublishSubscribeOpenError::DoesNotExist) => {
                    if loop_platform::signals::stop_requested() {
                        return Err(IpcError::Interrupted);
                    }
                    if let Some(theirs) = other_wire_versions(prefix).into_iter().next() {
                        return Err(IpcError::WireVersionMismatch {
                            prefix: prefix.clone(),
                            theirs,
                            ours: WIRE_LAYOUT_VERSION,
                        });
                    }
                    if start.elapsed() >= wait {
                        return Err(IpcError::NoPlant {
                            prefix: prefix.clone(),
                            waited_s: start.elapsed().as_secs_f64(),
                        });
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                // Samples of another size: another robot. Name it.
                Err(PublishSubscribeOpenError::IncompatibleTypes) if check_contract_too => {
                    if let Some(attrs) = listed_attributes(&names.state) {
                        check_contract(prefix, &attrs, cfg, N)?;
                    }
                    return Err(iox::<_>("open state service")(
                        PublishSubscribeOpenError::IncompatibleTypes,
                    ));
                }
                Err(e) => return Err(iox::<_>("open state service")(e)),
            }
        };
        if check_contract_too {
            use iceoryx2::service::port_factory::PortFactory;
            check_contract(prefix, state.attributes(), cfg, N)?;
        }
        // The other three are created right after the state service; give
        // them a moment while they do not exist yet.
        fn retry<T, E: std::fmt::Debug>(
            deadline: Instant,
            not_yet: impl Fn(&E) -> bool,
            mut open: impl FnMut() -> Result<T, E>,
        ) -> Result<T, IpcError> {
            loop {
                match open() {
                    Ok(v) => return Ok(v),
                    Err(e) if Instant::now() < deadline && not_yet(&e) => {
                        std::thread::sleep(Duration::from_millis(5))
                    }
                    Err(e) => return Err(iox::<_>("open loop services")(e)),
                }
            }
        }
        let ps_not_yet =
            |e: &PublishSubscribeOpenError| *e == PublishSubscribeOpenError::DoesNotExist;
        let ev_not_yet = |e: &EventOpenError| *e == EventOpenError::DoesNotExist;
        let deadline = start + wait + Duration::from_secs(2);
        let (torque_name, state_ev_name, torque_ev_name) = (
            service_name(&names.torque)?,
            service_name(&names.state_event)?,
            service_name(&names.torque_event)?,
        );
        let torque = retry(deadline, ps_not_yet, || {
            node.service_builder(&torque_name)
                .publish_subscribe::<TorqueCommand<N>>()
                .open()
        })?;
        let state_event = retry(deadline, ev_not_yet, || {
            node.service_builder(&state_ev_name).event().open()
        })?;
        let torque_event = retry(deadline, ev_not_yet, || {
            node.service_builder(&torque_ev_name).event().open()
        })?;
        Ok(LoopServices {
            state,
            state_event,
            torque,
            torque_event,
        })
    }
}

/// The plant's ports.
pub struct PlantPorts<const N: usize = 3> {
    /// Publishes states.
    pub state_pub: Publisher<Svc, JointState<N>, ()>,
    /// Wakes the controller.
    pub state_notifier: Notifier<Svc>,
    /// Receives torques.
    pub torque_sub: Subscriber<Svc, TorqueCommand<N>, ()>,
    /// Woken by the controller.
    pub torque_listener: Listener<Svc>,
}

/// The controller's ports.
pub struct ControllerPorts<const N: usize = 3> {
    /// Publishes torques.
    pub torque_pub: Publisher<Svc, TorqueCommand<N>, ()>,
    /// Wakes the plant.
    pub torque_notifier: Notifier<Svc>,
    /// Receives states.
    pub state_sub: Subscriber<Svc, JointState<N>, ()>,
    /// Woken by the plant.
    pub state_listener: Listener<Svc>,
}

/// The observer's ports (the bench's logger).
pub struct ObserverPorts<const N: usize = 3> {
    /// Every state (bounded buffer, oldest overwritten).
    pub state_sub: Subscriber<Svc, JointState<N>, ()>,
    /// Every torque (bounded buffer, oldest overwritten).
    pub torque_sub: Subscriber<Svc, TorqueCommand<N>, ()>,
}

impl<const N: usize> PlantPorts<N> {
    /// Creates the plant's ports on its services.
    pub fn new(s: &LoopServices<N>) -> Result<Self, IpcError> {
        Ok(PlantPorts {
            state_pub: s
                .state
                .publisher_builder()
                .max_loaned_samples(2)
                .create()
                .map_err(iox("state publisher"))?,
            state_notifier: s
                .state_event
                .notifier_builder()
                .create()
                .map_err(iox("state notifier"))?,
            torque_sub: s
                .torque
                .subscriber_builder()
                .buffer_size(8)
                .create()
                .map_err(iox("torque subscriber"))?,
            torque_listener: s
                .torque_event
                .listener_builder()
                .create()
                .map_err(iox("torque listener"))?,
        })
    }
}

impl<const N: usize> ControllerPorts<N> {
    /// Publishes one reply to tick `seq` and wakes the plant.
    #[inline]
    pub fn reply(
        &self,
        kind: loop_core::protocol::ReplyKind,
        seq: u64,
        tau: [f64; N],
        times: loop_core::protocol::ReplyTimes,
    ) -> Result<(), IpcError> {
        let cmd = loop_core::protocol::reply(kind, seq, tau, times);
        send(&self.torque_pub, &self.torque_notifier, cmd)
    }

    /// Creates the controller's ports; refuses a second controller.
    pub fn new(s: &LoopServices<N>, prefix: &str) -> Result<Self, IpcError> {
        let torque_pub = s
            .torque
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| match e {
                PublisherCreateError::ExceedsMaxSupportedPublishers => {
                    IpcError::ControllerAlreadyRunning {
                        prefix: prefix.into(),
                    }
                }
                e => iox::<_>("torque publisher")(e),
            })?;
        let torque_notifier = s
            .torque_event
            .notifier_builder()
            .create()
            .map_err(|e| match e {
                NotifierCreateError::ExceedsMaxSupportedNotifiers => {
                    IpcError::ControllerAlreadyRunning {
                        prefix: prefix.into(),
                    }
                }
                e => iox::<_>("torque notifier")(e),
            })?;
        Ok(ControllerPorts {
            torque_pub,
            torque_notifier,
            state_sub: s
                .state
                .subscriber_builder()
                .buffer_size(8)
                .create()
                .map_err(iox("state subscriber"))?,
            state_listener: s
                .state_event
                .listener_builder()
                .create()
                .map_err(iox("state listener"))?,
        })
    }
}

impl<const N: usize> ObserverPorts<N> {
    /// Subscribes to both streams with [`OBSERVER_BUFFER`] samples each.
    pub fn new(s: &LoopServices<N>) -> Result<Self, IpcError> {
        Ok(ObserverPorts {
            state_sub: s
                .state
                .subscriber_builder()
                .buffer_size(OBSERVER_BUFFER)
                .create()
                .map_err(iox("observer state subscriber"))?,
            torque_sub: s
                .torque
                .subscriber_builder()
                .buffer_size(OBSERVER_BUFFER)
                .create()
                .map_err(iox("observer torque subscriber"))?,
        })
    }
}

/// Watchers a loop's telemetry service admits at once.
pub const MAX_WATCHERS: usize = 4;

/// The telemetry service of a prefix (opened, or created by the first
/// side to come): one publisher (the plant's housekeeping thread), a few
/// watchers, the newest snapshot kept for a watcher that attaches late,
/// safe overflow so that a stalled watcher never holds the publisher.
pub fn telemetry_service(
    node: &Node<Svc>,
    prefix: &str,
) -> Result<ps::PortFactory<Svc, TelemetrySnapshot, ()>, IpcError> {
    node.service_builder(&service_name(&ServiceNames::new(prefix).telemetry)?)
        .publish_subscribe::<TelemetrySnapshot>()
        .max_publishers(1)
        .max_subscribers(MAX_WATCHERS)
        .history_size(1)
        .subscriber_max_buffer_size(4)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(iox("open or create the telemetry service"))
}

/// One end of a loop's telemetry: its port, with the node and the service
/// it lives on (all three stay on the thread that made them).
pub struct TelemetryEnd<P> {
    _node: Node<Svc>,
    _service: ps::PortFactory<Svc, TelemetrySnapshot, ()>,
    port: P,
}

/// The plant's end (its housekeeping thread).
pub type TelemetryPublisher = TelemetryEnd<Publisher<Svc, TelemetrySnapshot, ()>>;
/// A watcher's end (`bench watch`).
pub type TelemetryWatcher = TelemetryEnd<Subscriber<Svc, TelemetrySnapshot, ()>>;

impl<P> TelemetryEnd<P> {
    /// A node named for `role`, the telemetry service of the configured
    /// prefix (opened, or created), and the port `make` builds on it.
    fn connect(
        cfg: &Config,
        role: &str,
        make: impl FnOnce(&ps::PortFactory<Svc, TelemetrySnapshot, ()>) -> Result<P, IpcError>,
    ) -> Result<Self, IpcError> {
        let (node, _) = create_node(&cfg.services, role)?;
        let service = telemetry_service(&node, &cfg.services.prefix)?;
        let port = make(&service)?;
        Ok(TelemetryEnd {
            _node: node,
            _service: service,
            port,
        })
    }
}

impl TelemetryPublisher {
    /// Opens (or creates) the telemetry service of the configured prefix.
    pub fn open(cfg: &Config) -> Result<Self, IpcError> {
        Self::connect(cfg, "plant-telemetry", |s| {
            s.publisher_builder()
                .create()
                .map_err(iox("telemetry publisher"))
        })
    }

    /// Publishes one snapshot (a full watcher's oldest one is overwritten).
    pub fn publish(&self, s: &TelemetrySnapshot) -> Result<(), IpcError> {
        publish(&self.port, *s)
    }
}

impl TelemetryWatcher {
    /// Attaches to the telemetry of the configured prefix.
    pub fn attach(cfg: &Config) -> Result<Self, IpcError> {
        Self::connect(cfg, "bench-watch", |s| {
            s.subscriber_builder()
                .create()
                .map_err(iox("telemetry subscriber"))
        })
    }

    /// The newest snapshot received since the last call, if any.
    pub fn newest(&self) -> Result<Option<TelemetrySnapshot>, IpcError> {
        let mut newest = None;
        while let Some(s) = self.port.receive().map_err(iox("receive telemetry"))? {
            newest = Some(*s);
        }
        Ok(newest)
    }
}

/// Drains a listener's pending notifications without blocking.
#[inline]
pub fn drain_listener(l: &Listener<Svc>) {
    let _ = l.try_wait(|_| {});
}

/// Publishes one sample and wakes the peer: what every cycle sends. The
/// calls are counted as iceoryx2's in the allocation figures.
#[inline]
pub fn send<T: Copy + std::fmt::Debug + ZeroCopySend>(
    p: &Publisher<Svc, T, ()>,
    n: &Notifier<Svc>,
    value: T,
) -> Result<(), IpcError> {
    loop_platform::alloc_count::in_ipc(|| {
        publish(p, value)?;
        n.notify().map_err(iox("notify"))?;
        Ok(())
    })
}

/// Publishes one sample by value into a loaned shared-memory slot.
#[inline]
pub fn publish<T: Copy + std::fmt::Debug + ZeroCopySend>(
    p: &Publisher<Svc, T, ()>,
    value: T,
) -> Result<(), IpcError> {
    let sample = p.loan_uninit().map_err(iox("loan"))?;
    sample.write_payload(value).send().map_err(iox("send"))?;
    Ok(())
}

/// iceoryx2 receive errors on a real-time loop's subscriber, by cause.
/// A receive error is never read as "no sample": it is counted here and
/// reported in the process's summary and report (docs/faults.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct ReceiveErrors {
    /// More samples held than the subscriber may borrow at once.
    pub exceeds_max_borrows: u64,
    /// The subscriber could not connect to, or map the data of, a publisher.
    pub connection_failure: u64,
}

impl ReceiveErrors {
    /// The next sample waiting on `sub`, copied out (the slot is released
    /// at once); None when none waits, or when the receive failed, which
    /// is counted by cause. Counted as iceoryx2's in the allocation figures.
    #[inline]
    pub fn receive<T: Copy + std::fmt::Debug + ZeroCopySend>(
        &mut self,
        sub: &Subscriber<Svc, T, ()>,
    ) -> Option<T> {
        match loop_platform::alloc_count::in_ipc(|| sub.receive()) {
            Ok(s) => s.map(|s| *s),
            Err(e) => {
                self.count(&e);
                None
            }
        }
    }

    /// Books one error.
    #[inline]
    pub fn count(&mut self, e: &iceoryx2::port::ReceiveError) {
        use iceoryx2::port::ReceiveError as E;
        match e {
            E::ExceedsMaxBorrows => self.exceeds_max_borrows += 1,
            E::ConnectionFailure(_) => self.connection_failure += 1,
        }
    }

    /// Every error.
    pub fn total(&self) -> u64 {
        self.exceeds_max_borrows + self.connection_failure
    }

    /// For a summary line: " (2 exceeds-max-borrows, 0 connection-failure)",
    /// or nothing when there was no error.
    pub fn causes_text(&self) -> String {
        if self.total() == 0 {
            return String::new();
        }
        format!(
            " ({} exceeds-max-borrows, {} connection-failure)",
            self.exceeds_max_borrows, self.connection_failure
        )
    }
}

/// Number of subscribers/publishers connected to a pub-sub service.
pub fn connected<T: std::fmt::Debug + ZeroCopySend>(
    s: &ps::PortFactory<Svc, T, ()>,
) -> (usize, usize) {
    use iceoryx2::service::port_factory::PortFactory;
    (
        s.dynamic_config().number_of_publishers(),
        s.dynamic_config().number_of_subscribers(),
    )
}

#[cfg(test)]
mod service_name_tests {
    use super::*;

    #[test]
    fn names_carry_prefix_and_version() {
        let n = ServiceNames::new("abc");
        assert_eq!(n.state, format!("abc/v{WIRE_LAYOUT_VERSION}/state"));
        assert_ne!(n.state, n.torque);
        assert_ne!(n.state_event, n.torque_event);
    }

    #[test]
    #[allow(unsafe_code)]
    fn type_names_are_explicit() {
        // SAFETY: type_name only returns a static string.
        let names = unsafe {
            [
                <JointState as ZeroCopySend>::type_name(),
                <TorqueCommand as ZeroCopySend>::type_name(),
                TelemetrySnapshot::type_name(),
            ]
        };
        assert_eq!(names[0], "puma_ilc::JointState::v2");
        // Every wire type carries the layout version, as the services do.
        let suffix = format!("::v{WIRE_LAYOUT_VERSION}");
        for name in names {
            assert!(name.ends_with(&suffix), "{name} lacks {suffix}");
        }
    }

    /// The joint count is not in the type name but in the size, which
    /// iceoryx2 compares when a port's service is opened: a peer built for
    /// 6 joints cannot open a 3-joint loop's services, nor one for 3 a
    /// 2-joint loop's.
    #[test]
    fn a_peer_of_another_joint_count_cannot_open_the_services() {
        let node = NodeBuilder::new().create::<Svc>().unwrap();
        let name = format!("joint-count-test-{}", std::process::id());
        let name: ServiceName = name.as_str().try_into().unwrap();
        let _state = node
            .service_builder(&name)
            .publish_subscribe::<JointState>()
            .create()
            .unwrap();
        let six = node
            .service_builder(&name)
            .publish_subscribe::<JointState<6>>()
            .open();
        assert!(
            matches!(six, Err(PublishSubscribeOpenError::IncompatibleTypes)),
            "{six:?}"
        );
        let same = node
            .service_builder(&name)
            .publish_subscribe::<JointState<3>>()
            .open();
        assert!(same.is_ok(), "{same:?}");
        let torque: ServiceName = format!("{}-torque", name.as_str())
            .as_str()
            .try_into()
            .unwrap();
        let _torque = node
            .service_builder(&torque)
            .publish_subscribe::<TorqueCommand<2>>()
            .create()
            .unwrap();
        let three = node
            .service_builder(&torque)
            .publish_subscribe::<TorqueCommand>()
            .open();
        assert!(
            matches!(three, Err(PublishSubscribeOpenError::IncompatibleTypes)),
            "{three:?}"
        );
    }
}

#[cfg(test)]
mod receive_error_tests {
    use super::*;

    /// A real iceoryx2 service whose subscriber may borrow one sample: a
    /// second receive while the first sample is held is refused by
    /// iceoryx2 itself, and the loop's receive counts it instead of
    /// reading "no sample".
    #[test]
    fn an_iceoryx2_receive_error_is_counted_by_cause_not_read_as_no_sample() {
        let node = NodeBuilder::new().create::<Svc>().unwrap();
        let name = format!("receive-error-test-{}", std::process::id());
        let service = node
            .service_builder(&name.as_str().try_into().unwrap())
            .publish_subscribe::<u64>()
            .subscriber_max_borrowed_samples(1)
            .subscriber_max_buffer_size(4)
            .create()
            .unwrap();
        let publisher = service.publisher_builder().create().unwrap();
        let subscriber = service.subscriber_builder().create().unwrap();
        for v in [1u64, 2, 3] {
            publish(&publisher, v).unwrap();
        }
        let mut errors = ReceiveErrors::default();
        let held = subscriber.receive().unwrap().unwrap();
        assert_eq!(*held, 1);
        assert_eq!(errors.receive(&subscriber), None);
        assert_eq!(
            errors,
            ReceiveErrors {
                exceeds_max_borrows: 1,
                connection_failure: 0
            }
        );
        assert!(errors.causes_text().contains("1 exceeds-max-borrows"));
        drop(held);
        // Released: the samples behind it come through, and nothing more is counted.
        assert_eq!(errors.receive(&subscriber), Some(2));
        assert_eq!(errors.receive(&subscriber), Some(3));
        assert_eq!(errors.receive(&subscriber), None);
        assert_eq!(errors.total(), 1);
    }
}
