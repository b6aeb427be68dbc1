//! Measures which iceoryx2 calls of the real-time cycle allocate (iceoryx2
//! 0.10, ipc::Service) and pins what the README documents:
//! - receiving a sample and waiting on / draining a listener never allocate;
//! - `Publisher::loan_uninit` heap-allocates one small reference-counted
//!   handle per loaned sample (`ChunkMutSharedState::new` →
//!   `ArcThreadSafetyPolicy::new`); the payload itself lives in shared memory;
//! - `notify` allocates occasionally.
//!
//! If an iceoryx2 upgrade changes this, this test fails: update
//! docs/rt-setup.md, "Allocations on the real-time path", with the new
//! figures. The second test proves that the real-time pool serves all of it.
#![forbid(unsafe_code)]

use iceoryx2::prelude::Node;
use loop_core::wire::{JointState, TorqueCommand};
use loop_core::Config;
use loop_platform::alloc_count::{count_allocations, thread_system_count, CountingAllocator};
use loop_platform::deadline::DeadlineTimer;
use loop_transport::{self as ipc, ControllerPorts, LoopServices, PlantPorts};
use std::time::Duration;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// Both ends of a loop in this process: node, services, plant and controller ports.
fn loopback(name: &str) -> (Node<ipc::Svc>, LoopServices, PlantPorts, ControllerPorts) {
    let mut cfg = Config::default();
    cfg.services.prefix = format!("{name}-{}", std::process::id());
    let (node, _) = ipc::create_node(&cfg.services, "probe").unwrap();
    let services = LoopServices::create(&node, &cfg).unwrap();
    let plant = PlantPorts::new(&services).unwrap();
    let ctrl = ControllerPorts::new(&services, &cfg.services.prefix).unwrap();
    (node, services, plant, ctrl)
}

#[test]
fn hot_path_calls_measured() {
    let (node, services, plant, ctrl) = loopback("alloc-probe");
    let n = 1000u64;
    let mut timer = loop_platform::deadline::DeadlineTimer::new().unwrap();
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
        timer.arm_at(loop_platform::clock::now_ns() + 1_000_000);
        let (_, c) = count_allocations(|| {
            std::hint::black_box(
                timer.wait_readable(loop_platform::sys::listener_fd(&ctrl.state_listener)),
            );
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

// The real-time pool serves every allocation of a full cycle through the
// real iceoryx2 calls (loan, send, notify, wait, receive, both directions):
// 0 reach the system allocator. A block the pool cannot hold falls back,
// counted. The same cycles without the pool reach the system allocator
// once per loan, which shows the count can fail.

/// One round trip; returns (allocations, of which reached the system allocator).
fn cycle(
    plant: &PlantPorts,
    ctrl: &ControllerPorts,
    timer: &mut DeadlineTimer,
    i: u64,
) -> (u64, u64) {
    let system = thread_system_count();
    let (_, a) = count_allocations(|| {
        let state = JointState {
            seq: i,
            ..Default::default()
        };
        ipc::send(&plant.state_pub, &plant.state_notifier, state).unwrap();
        timer.arm_at(loop_platform::clock::now_ns() + 1_000_000);
        timer.wait_readable(loop_platform::sys::listener_fd(&ctrl.state_listener));
        ipc::drain_listener(&ctrl.state_listener);
        let got = ctrl.state_sub.receive().unwrap().map(|s| s.seq);
        assert_eq!(got, Some(i));
        let torque = TorqueCommand {
            seq: i,
            ..Default::default()
        };
        ipc::send(&ctrl.torque_pub, &ctrl.torque_notifier, torque).unwrap();
        while let Ok(Some(_)) = plant.torque_sub.receive() {}
        ipc::drain_listener(&plant.torque_listener);
    });
    // The armed scope counted the system-bound ones too.
    (a.count, thread_system_count() - system)
}

#[test]
fn every_cycle_through_iceoryx2_is_served_by_the_pool() {
    let (node, services, plant, ctrl) = loopback("pool-probe");
    let mut timer = DeadlineTimer::new().unwrap();
    let n = 2000u64;

    let pool = loop_platform::rt_pool::install().unwrap();
    let before = loop_platform::rt_pool::stats();
    let (mut total, mut system_cycles) = (0u64, 0u64);
    for i in 0..n {
        let (all, system) = cycle(&plant, &ctrl, &mut timer, i);
        total += all;
        if system > 0 {
            system_cycles += 1;
        }
    }
    let after = loop_platform::rt_pool::stats();
    // A block bigger than the pool falls back to the system allocator,
    // counted, and works.
    let system = thread_system_count();
    let (big, big_count) =
        count_allocations(|| vec![7u8; 2 * loop_platform::rt_pool::RT_POOL_BYTES]);
    assert_eq!(
        big.iter().map(|&b| b as u64).sum::<u64>(),
        14 * loop_platform::rt_pool::RT_POOL_BYTES as u64
    );
    assert_eq!(big_count.count, 1);
    assert_eq!(thread_system_count() - system, 1, "the fallback is counted");
    assert_eq!(
        loop_platform::rt_pool::stats().exhausted - after.exhausted,
        1
    );
    drop(big);
    drop(pool);
    println!(
        "with the pool: {total} allocations in {n} cycles, {system_cycles} cycles reached the system allocator; pool served {}, high-water {} B of {} B, exhausted {}",
        after.served - before.served,
        after.high_water_bytes,
        after.bytes,
        after.exhausted
    );
    assert!(
        total >= 2 * n,
        "iceoryx2 loans one handle per sample: {total} in {n} cycles"
    );
    assert_eq!(system_cycles, 0, "cycles that reached the system allocator");
    assert!(after.served - before.served >= total);
    assert!(after.high_water_bytes > 0 && after.high_water_bytes < after.bytes);
    assert_eq!(after.exhausted, 0, "no fallback in the cycles");

    // The same cycles without the pool: every loan reaches the system allocator.
    let mut system = 0;
    for i in n..n + 200 {
        system += cycle(&plant, &ctrl, &mut timer, i).1;
    }
    println!("without the pool: {system} system allocations in 200 cycles");
    assert!(system >= 400, "{system}");
    drop((plant, ctrl, services, node));
}
