//! The release thread's calls into the client allocate nothing: a counting global allocator
//! around many sends, completion polls and state reads against the simulated arm.

mod alloc_counter;

use intersync::dvrk::{self, DvrkConfig, LatencyConfig, SimArmConfig};
use intersync::rt::clock::{Clock, MonotonicClock};

fn now() -> u64 {
    MonotonicClock.now_ns()
}

#[test]
fn the_send_path_does_not_allocate() {
    let cfg = DvrkConfig {
        listen: "127.0.0.1:0".into(),
        streamer: "127.0.0.1:0".into(),
        ..DvrkConfig::default()
    };
    let arm = SimArmConfig {
        latency: LatencyConfig::Fixed { latency_s: 0.0 },
        ..SimArmConfig::default()
    };
    let mut link = dvrk::start(&cfg, &arm, now).unwrap();
    let start = link.client.wait_ready(2_000_000_000, now).unwrap();
    let mut goal = start.pose;
    let mut sent = 0;
    alloc_counter::watch();
    for k in 0..2_000 {
        goal.translation[0] = start.pose.translation[0] + 1e-6 * f64::from(k % 10);
        let t = now();
        let r = if k % 2 == 0 {
            link.client.servo_cp(&goal, t)
        } else {
            link.client.move_cp(&goal, t)
        };
        sent += u64::from(r.is_ok());
        let _ = link.client.jaw_move_jp(0.1, t);
        while link.client.try_completion().is_some() {}
        let _ = link.client.state();
        let _ = link.client.health(t);
    }
    alloc_counter::unwatch();
    assert_eq!(alloc_counter::allocations(), 0);
    assert!(sent > 1_000, "{sent} commands sent");
}
