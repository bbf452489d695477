//! Criterion benchmark: L_r + gradient (Eq. 6) for one frame, 12 and 6 sensors,
//! on the open body model. `empose bench body` reports frames/s over threads.

use criterion::{criterion_group, criterion_main, Criterion};
use empose_body::{BodyModel, Pose, PoseGradient, Vec3};
use empose_sensors::{LossConfig, Objective, Placement, RigState, SensorRig};

fn pose(model: &BodyModel, k: f64) -> Pose {
    let mut p = Pose::rest(model);
    for (j, r) in p.rotations.iter_mut().enumerate() {
        let s = ((j * 7) % 11) as f64 / 11.0 - 0.5;
        *r = Vec3::new(0.3 * s * k, -0.2 * s, 0.25 * s * k);
    }
    p.betas.iter_mut().enumerate().for_each(|(i, b)| *b = 0.2 * (i % 3) as f64 - 0.2);
    p
}

fn bench(c: &mut Criterion) {
    let model = BodyModel::open_default();
    for preset in ["12", "6"] {
        let rig = SensorRig::new(&model, &Placement::preset(preset, &model).unwrap()).unwrap();
        let mut st = RigState::default();
        rig.read(&model, &pose(&model, 1.1), &[], &mut st);
        let measured = st.readings.clone();
        let mask = vec![true; rig.len()];
        let objective = Objective { model: &model, rig: &rig, offsets: &[], config: LossConfig::default() };
        let p = pose(&model, 1.0);
        let mut grad = PoseGradient::zeros(&model);
        c.bench_function(&format!("loss_and_gradient_{preset}_sensors"), |b| {
            b.iter(|| objective.loss_and_gradient(&p, &measured, &mask, &mut st, &mut grad))
        });
        c.bench_function(&format!("read_{preset}_sensors"), |b| b.iter(|| rig.read(&model, &p, &[], &mut st)));
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
