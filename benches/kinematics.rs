//! Kinematics speed: IK for one pose (target ≤ 50 ns median) and FK from a nearby guess
//! (target ≤ 5 µs), on both shipped platforms.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use intersync::config::FirmwareConfig;
use intersync::kinematics::{FkParams, Pose};

fn platforms() -> [(&'static str, intersync::kinematics::Platform); 2] {
    let load = |f: &str| {
        FirmwareConfig::load(format!("{}/firmware_cfg/{f}", env!("CARGO_MANIFEST_DIR")).as_ref())
            .unwrap()
            .platform
    };
    [
        ("rotary", load("default.toml")),
        ("prismatic", load("linear_actuator.toml")),
    ]
}

fn kinematics(c: &mut Criterion) {
    let pose = Pose {
        x: 0.008,
        y: -0.004,
        z: 0.003,
        roll: 0.03,
        pitch: -0.02,
        yaw: 0.05,
    };
    // A guess one 1 kHz cycle away along a 25 mm, 0.2 Hz sine: Δx ≈ 31 µm.
    let guess = Pose {
        x: pose.x - 3.1e-5,
        ..pose
    };
    for (name, p) in platforms() {
        c.bench_function(&format!("ik/{name}"), |b| {
            b.iter(|| p.inverse(black_box(&pose)))
        });
        let q = p.inverse(&pose).unwrap();
        c.bench_function(&format!("fk/{name}/nearby_guess"), |b| {
            b.iter(|| p.forward(black_box(&q), black_box(&guess), FkParams::default()))
        });
    }
}

criterion_group!(benches, kinematics);
criterion_main!(benches);
