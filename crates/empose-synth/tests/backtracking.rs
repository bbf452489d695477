//! Backtracking (`Estimator::backtracking`): at inference a learned step is
//! taken only as far as it does not raise L_r. Checked on the shipped
//! 12-sensor model on the EM-simulated demo walk: with backtracking L_r never
//! rises from step to step (by more than its own rounding), and without it (Eq. 5 as trained) it does on some
//! frames, which is what backtracking is for.

use std::path::Path;

use empose_body::BodyModel;
use empose_model::gradient::Scratch;
use empose_model::{Estimator, Normalised};
use empose_motion::MotionClip;
use empose_synth::{Sensors, Synthesis};

#[test]
fn backtracking_steps_never_raise_l_r_and_full_steps_do() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let est = Estimator::load(&root.join("assets/models/lgd-rnn-12"), BodyModel::open_default()).unwrap();
    let clip = MotionClip::read(&root.join("assets/motion/demo-walk.npz")).unwrap();
    let sensors = Sensors::new(&est.model, &est.config.sensors).unwrap();
    let synth = Synthesis { em: Some(empose_em::EmConfig::default()), ..Synthesis::default() };
    let frames = 240;
    let seq = synth.sequence(&est.model, &sensors, &clip, 0.0, frames, 3).unwrap();
    let (normalised, initial) =
        est.clone().lgd_steps_at_inference(0).unwrap().estimate_params(&seq.readings, &seq.mask).unwrap();
    let gradient = est.gradient();
    let mut scratch = Scratch::default();
    let mut out = vec![0.0f32; initial[0].len()];
    let mut l_r = |frame: &Normalised, p: &[f32], scratch: &mut Scratch| {
        gradient.evaluate(p, &frame.measured, &frame.mask, scratch, &mut out).0
    };
    let (mut rises_in_full, mut lower_with_backtracking) = (0, 0);
    for (frame, start) in normalised.iter().zip(&initial) {
        let mut ends = [0.0; 2];
        for (end, backtracking) in ends.iter_mut().zip([true, false]) {
            let est = est.clone().backtracking(backtracking);
            let mut p = start.clone();
            let mut last = l_r(frame, &p, &mut scratch);
            for _ in 0..est.config.inference_steps() {
                est.lgd_step(frame, &mut p, &mut scratch);
                let l = l_r(frame, &p, &mut scratch);
                if backtracking {
                    let bound = last * (1.0 + empose_model::estimator::BACKTRACK_TOLERANCE);
                    assert!(l <= bound, "L_r rose from {last} to {l} with backtracking");
                } else if l > last {
                    rises_in_full += 1;
                }
                last = l;
            }
            *end = last;
        }
        if ends[0] < ends[1] {
            lower_with_backtracking += 1;
        }
    }
    println!("{rises_in_full} full steps raised L_r; backtracking ended lower on {lower_with_backtracking} of {frames} frames");
    assert!(rises_in_full > 0 && lower_with_backtracking > 0);
}
