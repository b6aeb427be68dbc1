//! The plant's housekeeping threads (telemetry and health) and what the
//! real-time loop shares with them: wait-free rings and a heartbeat.

use crate::args::PlantArgs;
use crate::status::{self, TrialStatus};
use crate::telemetry::{PlantTelemetry, PlantTick};
use loop_core::Config;
use loop_platform::health::{HealthCounts, HealthThread, Heartbeat};
use loop_platform::spsc;
use loop_stats::intervals::DrainThread;
use loop_transport::process::ProcessError;
use plant_report::TelemetryCounts;

/// What the real-time loop shares with the housekeeping threads: a
/// heartbeat per tick, a record per tick and a status record per completed
/// trial (wait-free, no allocation).
pub(crate) struct Telemetry {
    pub(crate) heartbeat: Heartbeat,
    pub(crate) status: spsc::Producer<TrialStatus>,
    pub(crate) ticks: spsc::Producer<PlantTick>,
}

/// The running telemetry and health threads.
pub(crate) struct Housekeeping {
    telemetry: DrainThread<TelemetryCounts>,
    health: HealthThread,
}

impl Housekeeping {
    /// Starts both threads on the housekeeping cores; returns them and the
    /// real-time side of their rings.
    pub(crate) fn start(
        cfg: &Config,
        args: &PlantArgs,
    ) -> Result<(Housekeeping, Telemetry), ProcessError> {
        let heartbeat = Heartbeat::default();
        let (ticks_tx, ticks_rx) = spsc::ring::<PlantTick>(loop_stats::intervals::RING_RECORDS);
        let (tcfg, hlog) = (cfg.clone(), args.hlog.clone());
        let telemetry = DrainThread::spawn(
            "plant-telemetry",
            loop_platform::cpus::housekeeping(&cfg.rt),
            ticks_rx,
            move || PlantTelemetry::new(&tcfg, hlog.as_deref()),
        )
        .map_err(|e| ProcessError::Other(format!("cannot start the telemetry thread: {e}")))?;
        let (status_tx, status_rx) = spsc::ring::<TrialStatus>(status::STATUS_RING);
        let health = HealthThread::for_process(
            "plant",
            "plant-health",
            &cfg.rt,
            heartbeat.clone(),
            status::status_out(args),
            status::status_lines(status_rx),
        )
        .map_err(|e| ProcessError::Other(format!("cannot start the health thread: {e}")))?;
        let shared = Telemetry {
            heartbeat,
            status: status_tx,
            ticks: ticks_tx,
        };
        Ok((Housekeeping { telemetry, health }, shared))
    }

    /// Stops both threads; what each did.
    pub(crate) fn stop(self) -> (HealthCounts, TelemetryCounts) {
        let health = self.health.stop();
        (health, self.telemetry.stop().unwrap_or_default())
    }
}
