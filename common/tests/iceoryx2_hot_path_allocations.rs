//! Measures which iceoryx2 calls of the real-time cycle allocate (iceoryx2
//! 0.10, ipc::Service) and pins what the README documents:
//! - receiving a sample and waiting on / draining a listener never allocate;
//! - `Publisher::loan_uninit` heap-allocates one small reference-counted
//!   handle per loaned sample (`ChunkMutSharedState::new` →
//!   `ArcThreadSafetyPolicy::new`); the payload itself lives in shared memory;
//! - `notify` allocates occasionally.
//!
//! If an iceoryx2 upgrade changes this, this test fails: update the README's
//! "Allocations on the real-time path" section with the new figures.

use common::alloc_count::{count_allocations, CountingAllocator};
use common::ipc::{self, ControllerPorts, LoopServices, PlantPorts};
use common::wire::{JointState, TorqueCommand};
use common::Config;
use std::time::Duration;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

#[test]
fn hot_path_calls_measured() {
    let mut cfg = Config::default();
    cfg.services.prefix = format!("alloc-probe-{}", std::process::id());
    let (node, _) = ipc::create_node(&cfg.services, "probe").unwrap();
    let services = LoopServices::create(&node, &cfg).unwrap();
    let plant = PlantPorts::new(&services).unwrap();
    let ctrl = ControllerPorts::new(&services, &cfg.services.prefix).unwrap();
    let n = 1000u64;
    let mut timer = common::deadline::DeadlineTimer::new().unwrap();
    let mut totals = [0u64; 6];
    for i in 0..n {
        let (_, a) = count_allocations(|| {
            ipc::publish(
                &plant.state_pub,
                JointState {
                    seq: i,
                    ..Default::default()
                },
            )
            .unwrap()
        });
        let (_, b) = count_allocations(|| plant.state_notifier.notify().unwrap());
        timer.arm_at(common::clock::now_ns() + 1_000_000);
        let (_, c) = count_allocations(|| {
            std::hint::black_box(timer.wait_readable(ipc::listener_fd(&ctrl.state_listener)));
            ipc::drain_listener(&ctrl.state_listener)
        });
        let (got, d) = count_allocations(|| ctrl.state_sub.receive().unwrap().map(|s| *s));
        assert_eq!(got.map(|s| s.seq), Some(i));
        let (_, e) = count_allocations(|| {
            ipc::publish(
                &ctrl.torque_pub,
                TorqueCommand {
                    seq: i,
                    ..Default::default()
                },
            )
            .unwrap()
        });
        let (_, f) = count_allocations(|| ctrl.torque_notifier.notify().unwrap());
        while let Ok(Some(_)) = plant.torque_sub.receive() {}
        ipc::drain_listener(&plant.torque_listener);
        for (t, s) in totals.iter_mut().zip([a, b, c, d, e, f]) {
            *t += s.count;
        }
    }
    let names = [
        "publish state",
        "notify state",
        "wait+drain listener",
        "receive state",
        "publish torque",
        "notify torque",
    ];
    for (name, t) in names.iter().zip(totals) {
        println!(
            "iceoryx2 {name:<22}: {:.3} allocations per call",
            t as f64 / n as f64
        );
    }
    assert_eq!(totals[2], 0, "waiting on / draining a listener allocated");
    assert_eq!(totals[3], 0, "receive allocated");
    // One handle per loan (and rarely more from send), as documented.
    assert!(
        totals[0] >= n && totals[0] <= 2 * n,
        "publish state: {} allocations in {n} calls",
        totals[0]
    );
    assert!(
        totals[4] >= n && totals[4] <= 2 * n,
        "publish torque: {} allocations in {n} calls",
        totals[4]
    );
    assert!(
        totals[1] < n && totals[5] < n,
        "notify allocates at most occasionally"
    );
    drop((plant, ctrl, services, node));
    std::thread::sleep(Duration::from_millis(1));
}
