//! Which sensors a body wears: random subsets of a checkpoint's sensors, for
//! training one estimator that serves any sensor set (issue 13, item 6) and for
//! scoring it per subset size. The anchor of the normalisation (`back`) is in
//! every subset: without it the input frame has no origin.

use anyhow::{bail, Result};
use rand::seq::SliceRandom;
use rand::Rng;

use empose_sensors::{SensorReading, PRESET_6};

/// The sensor every subset keeps (the normalisation's anchor).
pub const ANCHOR: &str = "back";

/// A random subset of `k` of `names` that holds the anchor, as presence flags in
/// `names`' order; errors when `names` lacks the anchor or has fewer than `k`.
pub fn random_subset(names: &[String], k: usize, rng: &mut impl Rng) -> Result<Vec<bool>> {
    let Some(anchor) = names.iter().position(|n| n == ANCHOR) else {
        bail!("a sensor subset keeps '{ANCHOR}', the anchor, and the sensors {names:?} lack it");
    };
    if k == 0 || k > names.len() {
        bail!("a subset of {k} sensors out of {} is not possible (1 to {})", names.len(), names.len());
    }
    let mut others: Vec<usize> = (0..names.len()).filter(|&i| i != anchor).collect();
    others.shuffle(rng);
    let mut kept = vec![false; names.len()];
    kept[anchor] = true;
    for &i in others.iter().take(k - 1) {
        kept[i] = true;
    }
    Ok(kept)
}

/// The presence flags of `subset` (sensor names) in `names`' order; errors name
/// a sensor of the subset that `names` lacks, or a subset without the anchor.
pub fn named_subset(names: &[String], subset: &[String]) -> Result<Vec<bool>> {
    if !subset.iter().any(|n| n == ANCHOR) {
        bail!("the sensors {subset:?} lack '{ANCHOR}', the anchor every estimate is made relative to");
    }
    if let Some(n) = subset.iter().find(|n| !names.contains(n)) {
        bail!("sensor '{n}' is not one of the estimator's {names:?}");
    }
    Ok(names.iter().map(|n| subset.contains(n)).collect())
}

/// The training draw of one sequence's sensors (`min` > 0): a quarter of the
/// sequences keep every sensor, `preset_share` the paper's 6-sensor preset (when
/// `names` hold it), the rest a random subset of `min` to all but one.
pub fn training_subset(names: &[String], min: usize, preset_share: f64, rng: &mut impl Rng) -> Result<Vec<bool>> {
    let n = names.len();
    let preset: Vec<String> = PRESET_6.iter().map(|s| s.to_string()).collect();
    let has_preset = preset.iter().all(|p| names.contains(p));
    let u: f64 = rng.random();
    if u < 0.25 || min >= n {
        return Ok(vec![true; n]);
    }
    if u < 0.25 + preset_share && has_preset {
        return named_subset(names, &preset);
    }
    let k = rng.random_range(min.max(1)..n);
    random_subset(names, k, rng)
}

/// Marks the sensors not `kept` missing in every frame of `readings`/`mask`
/// (frames x sensors), their readings replaced by the absent reading.
pub fn wear(kept: &[bool], readings: &mut [SensorReading], mask: &mut [bool]) {
    let s = kept.len().max(1);
    for (k, (r, m)) in readings.iter_mut().zip(mask.iter_mut()).enumerate() {
        if !kept[k % s] {
            *m = false;
            *r = SensorReading::absent();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn twelve() -> Vec<String> {
        empose_sensors::PRESET_12.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn random_subsets_have_the_size_asked_and_the_anchor_and_vary() {
        let names = twelve();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut seen = std::collections::HashSet::new();
        for k in 1..=12 {
            for _ in 0..20 {
                let kept = random_subset(&names, k, &mut rng).unwrap();
                assert_eq!(kept.iter().filter(|&&b| b).count(), k);
                assert!(kept[0], "the anchor 'back' is first and kept");
                seen.insert(kept);
            }
        }
        assert!(seen.len() > 100, "only {} distinct subsets", seen.len());
        assert!(random_subset(&names, 13, &mut rng).unwrap_err().to_string().contains("13 sensors out of 12"));
        let no_anchor: Vec<String> = names[1..].to_vec();
        assert!(random_subset(&no_anchor, 3, &mut rng).unwrap_err().to_string().contains("'back'"));
    }

    #[test]
    fn the_training_draw_mixes_all_the_preset_and_random_sizes() {
        let names = twelve();
        let preset = named_subset(&names, &PRESET_6.map(String::from)).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let (mut all, mut six, mut sizes) = (0, 0, [0usize; 13]);
        for _ in 0..4000 {
            let kept = training_subset(&names, 6, 0.25, &mut rng).unwrap();
            let k = kept.iter().filter(|&&b| b).count();
            assert!((6..=12).contains(&k) && kept[0], "{kept:?}");
            all += usize::from(k == 12);
            six += usize::from(kept == preset);
            sizes[k] += 1;
        }
        assert!((900..1100).contains(&all), "{all} of 4000 keep every sensor");
        assert!((900..1150).contains(&six), "{six} of 4000 are the 6-sensor preset");
        assert!(sizes[7..12].iter().all(|&c| c > 250), "{sizes:?}");
        // Half the sequences on the preset, when asked.
        let six = (0..4000).filter(|_| training_subset(&names, 6, 0.5, &mut rng).unwrap() == preset).count();
        assert!((1900..2150).contains(&six), "{six} of 4000 are the preset");
    }

    #[test]
    fn named_subsets_name_what_is_wrong_and_wearing_masks_every_frame() {
        let names = twelve();
        let err = named_subset(&names, &["back".into(), "tail".into()]).unwrap_err().to_string();
        assert!(err.contains("'tail'"), "{err}");
        assert!(named_subset(&names, &["head".into()]).unwrap_err().to_string().contains("'back'"));
        let kept = named_subset(&names[..3], &["back".into(), "right_lower_arm".into()]).unwrap();
        assert_eq!(kept, [true, false, true]);
        let present = SensorReading { position: empose_body::Vec3::new(1.0, 2.0, 3.0), ..SensorReading::absent() };
        let mut readings = vec![present; 6];
        let mut mask = vec![true; 6];
        wear(&kept, &mut readings, &mut mask);
        assert_eq!(mask, [true, false, true, true, false, true]);
        assert_eq!(readings[4], SensorReading::absent());
        assert_eq!(readings[3], present);
    }
}
