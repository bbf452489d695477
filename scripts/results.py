#!/usr/bin/env python3
"""Results tables and figures of docs/results.md, from one script (issue 5, item 6; issue 11, item 8; issue 13).

Trains the comparison models of Table 2 (ResNet, BiRNN, LGD-RNN; 6 and 12
sensors), the Table 3 ablations (no RNN, positions only, orientations only,
skin-trained, no t, no [R|t], the temporal gate), the Table 4 cross-subject
models (LGD-RNN and BiRNN on the offsets of four fixed subjects) and the
cross-dataset models (LGD-RNN trained on Bandai Namco alone, and the pair with
both datasets trained again with a second seed), all with the same
budget on one import of both datasets; evaluates them, the shipped models and
the optimisation baselines (Table 1) on the Bandai test split with and without
the EM tracker model, on the CMU test clips, (cross-dataset) on all CMU clips
and on the held-out ones (test and validation) worn by several subjects, and
(Table 4) on an unseen fifth subject calibrated with and without reference
poses; and draws the figures (Fig. 6 per-sensor EM accuracy, Fig. 7 hard poses,
MPJPE against dropped samples, metal and calibration error) with `empose plot`
and `empose render`.

  source <(scripts/install-libtorch.sh --env)
  cargo build --release -p empose-cli --features train
  python3 scripts/results.py --data data/motion --runs runs/results --steps 1000 --jobs 2 --clips 50

(add --remeasure-data on a new import, so that the shipped models and the fits are measured on it). On
2026-12-25 the 24 comparison runs took 62 min as two queues of one thread each (`--train-only --only NAME
--threads 1`), the measurements 27 min on both cores (nothing beside them until their last 8 min, after every
timed figure, when a CI run started).

Runs that already have a checkpoint are not retrained (delete them to redo). Every measurement is
kept in docs/results-data (committed) with the SHA-256 of the weights it used, so a later session
regenerates the document without retraining what it does not change: a run that is gone but was
measured in full (docs/results-data/runs.json) is not retrained.
"""
import argparse
import hashlib
import json
import os
import re
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EMPOSE = os.path.join(ROOT, "target", "release", "empose")


def run(args, capture=False):
    print("+ empose " + " ".join(args), file=sys.stderr, flush=True)
    if capture:
        return subprocess.run([EMPOSE] + args, check=True, stdout=subprocess.PIPE, text=True).stdout
    subprocess.run([EMPOSE] + args, check=True)
    return None


# name, sensors, extra training flags
RUNS = [
    ("resnet-6", 6, ["--arch", "resnet"]),
    ("resnet-12", 12, ["--arch", "resnet"]),
    ("birnn-6", 6, ["--arch", "birnn"]),
    ("birnn-12", 12, ["--arch", "birnn"]),
    ("lgd-rnn-6", 6, ["--arch", "lgd-rnn"]),
    ("lgd-rnn-12", 12, ["--arch", "lgd-rnn"]),
    ("ablation-no-rnn-12", 12, ["--arch", "lgd"]),
    ("ablation-pos-only-12", 12, ["--arch", "lgd-rnn", "--pos-only"]),
    ("ablation-ori-only-12", 12, ["--arch", "lgd-rnn", "--ori-only"]),
    ("ablation-no-offsets-12", 12, ["--arch", "lgd-rnn", "--no-offsets"]),
    ("ablation-no-t-12", 12, ["--arch", "lgd-rnn", "--offsets", "no-t"]),
    ("ablation-no-rt-12", 12, ["--arch", "lgd-rnn", "--offsets", "no-rt"]),
    ("ablation-gate-12", 12, ["--arch", "lgd-rnn", "--gate"]),
    ("lgd-rnn-any-12", 12, ["--arch", "lgd-rnn", "--subsets", "6"]),
    ("lgd-rnn-6-bandai-only", 6, ["--arch", "lgd-rnn", "--dataset", "bandai-namco"]),
    ("lgd-rnn-12-bandai-only", 12, ["--arch", "lgd-rnn", "--dataset", "bandai-namco"]),
] + [(f"{name}-seed2", sensors, flags + ["--seed", "2"]) for name, sensors, flags in (
    # The cross-dataset pairs a second time: at this budget a reseed moves the CMU test clips' figures by as
    # much as the datasets do (docs/estimator.md, "At the comparison budget").
    ("lgd-rnn-6", 6, ["--arch", "lgd-rnn"]),
    ("lgd-rnn-12", 12, ["--arch", "lgd-rnn"]),
    ("lgd-rnn-6-bandai-only", 6, ["--arch", "lgd-rnn", "--dataset", "bandai-namco"]),
    ("lgd-rnn-12-bandai-only", 12, ["--arch", "lgd-rnn", "--dataset", "bandai-namco"]))]
# The CMU clips no with-CMU model trained on (test and validation), each worn by this many subjects.
HELD_OUT_WEARERS = 5
# The shipped recipes (assets/models/README.md; seed 2, the seed both shipped with when these were trained:
# lgd-rnn-12 ships its seed 1 since) trained on Bandai Namco alone (`--dataset bandai-namco`): the
# shipped models' own studio check. Trained by hand (2026-12-25, third session, 41 min
# of running for 12 sensors, stopped for 11 in the middle and resumed, and 35 for 6, one thread each, beside
# each other and other work), not by this script, whose budget is the comparison one.
RECIPE_BANDAI_ONLY = "-shipped-recipe-bandai-only"
# The rows of the cross-dataset table, in its order (the " as run" rows are appended where they are used).
CROSS_DATASET = [f"{n}-{s}{v}" for s in (6, 12) for n, v in (
    ("lgd-rnn", "-bandai-only"), ("lgd-rnn", "-bandai-only-seed2"), ("lgd-rnn", ""), ("lgd-rnn", "-seed2"),
    ("lgd-rnn", RECIPE_BANDAI_ONLY), ("shipped lgd-rnn", ""))]
FITS = [("pos-ori", 6), ("pos-only", 6), ("pos-ori", 12), ("pos-only", 12)]
# Table 1's pose prior (issue 13, item 1): the shipped mixture against the VAE of assets/priors,
# each at its prior weight (lambda_p), chosen on the validation clips below.
PRIORS = [("mixture, 32 components (shipped)", "assets/priors/pose-gmm-32.safetensors", 0.1),
          ("VAE, latent 32", "assets/priors/pose-vae-32.safetensors", 0.1),
          ("VAE, latent 32", "assets/priors/pose-vae-32.safetensors", 0.03)]
VAE_WEIGHT = 0.03
PRIOR_CLIPS = 30
# Table 4: trained on the offsets of subjects 1-4 (made by `empose sensors subject --seed k`), tested on subject 5.
KNOWN_SUBJECTS, UNSEEN_SUBJECT = [1, 2, 3, 4], 5
CROSS_SUBJECT = [("lgd-rnn-6-subjects-1-4", 6, ["--arch", "lgd-rnn"]), ("birnn-6-subjects-1-4", 6, ["--arch", "birnn"]),
                 ("lgd-rnn-12-subjects-1-4", 12, ["--arch", "lgd-rnn"]), ("birnn-12-subjects-1-4", 12, ["--arch", "birnn"])]


def subject_file(runs, k):
    return os.path.join(runs, "subjects", f"subject-{k}.toml")
BANDAI, CMU = "bandai-namco", "cmu-iclone"
# The any-subset model fine-tuned from the shipped lgd-rnn-12 (issue 13, item 6): shipped in
# assets/models when within 10% of both dedicated models.
ANY_FINE_TUNE = "lgd-rnn-any-12 fine-tune"
SHIPPED_ANY = os.path.join(ROOT, "assets/models/lgd-rnn-any-12")


# Robustness sweeps (issue 13, item 5): the methods, and the points of each sweep.
SWEEP_METHODS = [("LGD-RNN (shipped lgd-rnn-12)", "checkpoint", "shipped lgd-rnn-12"),
                 ("BiRNN (birnn-12)", "checkpoint", "birnn-12"),
                 ("pos+ori (empose fit)", "method", "pos-ori")]
DROP_FRACTIONS = [0.0, 0.1, 0.2, 0.3, 0.5]
BURST_LEN = 6.0
METAL_STRENGTHS = [0.0, 20000.0, 50000.0, 100000.0, 200000.0]
METAL_POSITION = [0.0, 0.0, 0.4]
CALIBRATION_ERRORS = [(0.0, 0.0), (5.0, 2.0), (10.0, 4.0), (20.0, 8.0), (40.0, 16.0)]


def weights_of(ckpt):
    """The file a measurement depends on: a checkpoint's weights, or an optimisation baseline's prior."""
    return os.path.join(ckpt, "weights.safetensors") if not ckpt.endswith(".safetensors") else ckpt


# The version of the code's measurement that a cached value must come from. 2 (2026-12-21): the
# estimator and the fit write the fixed joints (the open model's hip joints, fingers) at their T-pose
# rotations, as motion data holds them, instead of at zero (docs/estimator.md, "The fixed joints").
# A value of an earlier version is measured again where its weights are here; where they are gone it
# is shown marked STALE_MARK.
MEASURE_VERSION = 2
VERSION_TIME = 1797883200  # 2026-12-21 20:00 UTC: a per-machine measurement older than this is of version 1
STALE_MARK = " †"
STALE = set()
# The body every measurement synthesises its sensors on. A cached value records the SHA-256 of the
# body asset it was measured with; one of another body (or none recorded: before 2026-12-24's
# symmetric skin weights, docs/body-model.md) is measured again where its weights are here, and where
# they are gone it is shown marked BODY_MARK.
BODY = os.path.join(ROOT, "assets", "body", "empose-open.npz")
BODY_SHA = hashlib.sha256(open(BODY, "rb").read()).hexdigest()
BODY_MARK = " ‡"
OTHER_BODY = set()
# The import every measurement reads its clips from, named by the SHA-256 of its manifest.json (which
# lists every clip's figures, so a changed import has another). A cached value records it; one recorded
# without it was measured on OLD_IMPORT_SHA, the import made before 2026-12-24's steady twist repair.
# A value of another import is reused and its row marked DATA_MARK where its weights are unchanged (a
# comparison model trained on that import is not made comparable by measuring it again), unless
# --remeasure-data asks; a model whose weights changed is measured on this one.
OLD_IMPORT_SHA = "033cbf50d5beb32081d14099ae2f8bfad507fa0e21ca4485a1be50fd74013a55"
# The import both shipped models were trained on (docs/estimator.md, "Recipes against recipes").
CURRENT_IMPORT_SHA = "13820321b35603273216614f38be5b040f5febe64ea17a913affff7e8162139f"
# The import made after the steady twist repair and before 2026-12-24's split repair (docs/motion.md,
# "Split": two CMU clips in other splits).
STEADY_IMPORT_SHA = "46d8c11104e91d6faa7cbc980f5bfbb1d7d407f8d4f378a357bb6edac351660b"
DATA_SHA = None  # set from --data
REMEASURE_DATA = False
DATA_MARK = " §"
OTHER_DATA = {}  # key: the import's SHA-256


def measurement(committed_dir, legacy_dir, key, ckpt, args):
    """`empose ARGS --json`, cached in `committed_dir` (in git, so that a later session need not retrain
    what was measured) with the SHA-256 of the weights it used: reused while those weights are unchanged,
    or when they are gone (a run of an earlier session). A measurement in `legacy_dir` newer than the
    weights (this script's earlier, per-machine cache) is taken over."""
    name = key.replace(" ", "_") + ".json"
    path, legacy = os.path.join(committed_dir, name), os.path.join(legacy_dir, name)
    weights = weights_of(ckpt)
    stamp = hashlib.sha256(open(weights, "rb").read()).hexdigest() if os.path.exists(weights) else None
    # A run as `empose` runs it (AS_RUN) also depends on the sidecar's inference settings
    # (`inference_iterations`, `complete_iterations`); values from before this was recorded have none.
    sidecar = os.path.join(ckpt, "config.json")
    config = hashlib.sha256(open(sidecar, "rb").read()).hexdigest() if os.path.isfile(sidecar) else None
    if os.path.exists(path):
        cached = json.load(open(path))
        same_inputs = cached["weights_sha256"] == stamp and cached.get("config_sha256", config) == config
        current = cached.get("measure_version", 1) >= MEASURE_VERSION
        same_body = cached.get("body_sha256") == BODY_SHA
        same_data = cached.get("data_sha256", OLD_IMPORT_SHA) == DATA_SHA
        if stamp is None or (same_inputs and current and same_body and (same_data or not REMEASURE_DATA)):
            if not current:
                STALE.add(key.replace(" ", "_"))
            elif not same_body:
                OTHER_BODY.add(key.replace(" ", "_"))
            if current and not same_data:
                OTHER_DATA[key.replace(" ", "_")] = cached.get("data_sha256", OLD_IMPORT_SHA)
            return cached["value"]
    if stamp is None:
        sys.exit(f"{key}: no measurement and no weights at {weights}")
    if os.path.exists(legacy) and os.path.getmtime(legacy) > max(os.path.getmtime(weights), os.path.getmtime(BODY),
                                                                  VERSION_TIME):
        value = json.load(open(legacy))
    else:
        value = json.loads(run(args, capture=True))
    os.makedirs(committed_dir, exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump({"weights_sha256": stamp, "config_sha256": config, "body_sha256": BODY_SHA, "data_sha256": DATA_SHA,
                   "measure_version": MEASURE_VERSION, "args": args, "value": value}, f,
                  indent=1)
    os.replace(path + ".tmp", path)
    return value


def measured_before(committed_dir, name):
    """Whether an earlier regeneration measured run `name` in full (runs.json, committed)."""
    index = os.path.join(committed_dir, "runs.json")
    return os.path.exists(index) and name in json.load(open(index))["measured"]


# The shipped models as the program runs them by default (shape pooled over the sequence, the
# checkpoint's own inference steps); every other checkpoint row runs as the paper's models do.
AS_RUN = " as run"


def as_trained(ckpt):
    """`eval` flags that run a checkpoint as the paper's models run: each frame's own shape estimate and
    the learned gradient steps it was trained with, each in full, the learned estimate alone (docs/estimator.md,
    "The shape, pooled", "Backtracking"; docs/fit.md, "Refitting only where the learned estimate disagrees").
    Measurements made before backtracking or the refit existed ran so without their flags."""
    cfg = os.path.join(ckpt, "config.json")
    steps = ["--lgd-steps", str(json.load(open(cfg))["sizes"]["iterations"])] if os.path.exists(cfg) else []
    return ["--per-frame-shape", "--no-backtrack", "--no-refit"] + steps


def measure_model(a, measured, cmu_clips, name, ckpt, results, bench):
    """A checkpoint's rows of Tables 2 and 3 and the cross-dataset table, into `results` and `bench`;
    `cmu_clips`: the files of all CMU clips and of the held-out ones."""
    all_cmu, held_out = cmu_clips
    pin = [] if name.endswith(AS_RUN) else as_trained(ckpt)
    for em in (False, True):
        args = ["eval", "--checkpoint", ckpt, "--data", a.data, "--dataset", BANDAI, "--clips", str(a.clips),
                "--json", "--seed", "7"] + (["--em"] if em else []) + pin
        results[(name, "bandai-em" if em else "bandai")] = measured(
            f"{name}-{a.clips}{'-em' if em else ''}", ckpt, args)
    args = ["eval", "--checkpoint", ckpt, "--data", a.data, "--dataset", CMU, "--json", "--seed", "7", "--em"] + pin
    results[(name, "cmu-test")] = measured(f"{name}-cmu-test-em", ckpt, args)
    if name.startswith("lgd-rnn") or name.startswith("shipped"):
        args = ["eval", "--checkpoint", ckpt, "--data"] + all_cmu + ["--json", "--seed", "7", "--em"] + pin
        results[(name, "cmu-all")] = measured(f"{name}-cmu-all-em", ckpt, args)
    if name.removesuffix(AS_RUN) in CROSS_DATASET:
        args = ["eval", "--checkpoint", ckpt, "--data"] + held_out + [
            "--json", "--seed", "7", "--em", "--wearers", str(HELD_OUT_WEARERS)] + pin
        results[(name, "cmu-held-out")] = measured(f"{name}-cmu-held-out-em-w{HELD_OUT_WEARERS}", ckpt, args)
    if name.endswith("-seed2") or name.endswith(RECIPE_BANDAI_ONLY):  # in the cross-dataset table only, no speed
        return
    timed = measured(f"{name}-bench", ckpt, ["bench", "infer", "--checkpoint", ckpt, "--json"])
    # `bench infer` times the default and the checkpoint as trained (every step in full, the trained number
    # of steps, each frame's own shape), which a pinned row runs. A bench measured before 2026-12-25's
    # sixth session has "full_steps" instead (every step in full, the sidecar's number of them), the same
    # for a checkpoint whose sidecar sets no inference steps; before backtracking it has neither.
    bench[name] = timed if name.endswith(AS_RUN) else timed.get("as_trained", timed.get("full_steps", timed))


def short_name(sensor):
    """right_lower_arm -> R lower arm: a bar label that fits under its bar."""
    side, _, rest = sensor.partition("_")
    return f"{side[0].upper()} {rest.replace('_', ' ')}" if side in ("left", "right") else sensor.replace("_", " ")


def figures(a, measured, checkpoints, prior, manifest):
    """Fig. 6, Fig. 7 and the robustness plots: PNGs in docs/img, their chart JSON beside the runs."""
    fig_dir = os.path.join(a.runs, "figures")
    img = os.path.join(ROOT, "docs", "img")
    os.makedirs(fig_dir, exist_ok=True)

    def plot(name, chart, size):
        spec = os.path.join(fig_dir, name + ".json")
        with open(spec, "w") as f:
            json.dump(chart, f, indent=1)
        run(["plot", spec, "--out", os.path.join(img, name + ".png"), "--size", size, "--force"])

    def clip(dataset, content=None, name=None, split="test"):
        for c in manifest["clips"]:
            if c["dataset"] == dataset and c["split"] == split and (content is None or c.get("content") == content) \
                    and (name is None or c["file"] == name):
                return os.path.join(a.data, c["file"])
        sys.exit(f"no {dataset} {split} clip {content or name} in {a.data}")

    # Fig. 6: per-sensor EM accuracy on an arms-overhead-and-down clip (Bandai has no jumping jacks).
    jj = clip(BANDAI, content="raise-up-both-hands")
    rec = os.path.join(fig_dir, "fig6-recording.npz")
    run(["simulate", "--motion", jj, "--sensors", "12", "--em", "--seed", "7", "--out", rec, "--force"], capture=True)
    acc = json.loads(run(["accuracy", "--a", rec, "--json"], capture=True))["sensors"]
    plot("fig6-em-accuracy", {
        "kind": "bars", "title": f"EM tracker against the clean sensors, {os.path.basename(jj)} (12 sensors)",
        "categories": [short_name(x["name"]) for x in acc],
        "series": [{"name": "median position error, mm", "y": [x["median_pos_mm"] for x in acc]},
                   {"name": "median angle error, degrees", "y": [x["median_ang_deg"] for x in acc]}]}, "1100x560")

    # Fig. 7: estimate next to truth on the hardest held-out clip (climbing, jumping down, dangling);
    # 001_08, drawn here before 2026-12-24, is a training clip since the split's repair.
    hard = clip(CMU, name="001_14.npz", split="validation")
    for sensors in (12, 6):
        rec = os.path.join(fig_dir, f"fig7-recording-{sensors}.npz")
        run(["simulate", "--motion", hard, "--sensors", str(sensors), "--em", "--seed", "7", "--out", rec, "--force"],
            capture=True)
        run(["render", "--recording", rec, "--checkpoint", checkpoints[f"shipped lgd-rnn-{sensors}"], "--causal",
             "--sensors", str(sensors), "--size", "160x240", "--columns", "8", "--force",
             "--out", os.path.join(img, f"fig7-{sensors}.png")])

    # Robustness: MPJPE (all frames, causal where the method is) against one fault at a time.
    def sweep(key, flags):
        out = {}
        for label, kind, what in SWEEP_METHODS:
            if kind == "checkpoint":
                ckpt = checkpoints[what]
                base = ["eval", "--checkpoint", ckpt] + (["--causal"] if "lgd" in what else []) + as_trained(ckpt)
                stamp = ckpt
            else:
                base = ["eval", "--method", what, "--sensors", "12"]
                stamp = prior
            args = base + ["--data", a.data, "--dataset", BANDAI, "--clips", str(a.sweep_clips), "--json",
                           "--seed", "7", "--em"] + flags
            out[label] = measured(f"sweep-{key}-{what.replace(' ', '_')}-{a.sweep_clips}", stamp, args)
        return out

    def lines(name, title, x_label, xs, results, x_of=None):
        series = []
        for label, _, _ in SWEEP_METHODS:
            rs = [r[label] for r in results]
            series.append({"name": label, "x": [x_of(r) if x_of else x for x, r in zip(xs, rs)],
                           "y": [r["all_frames"]["mpjpe_mm"] for r in rs]})
        plot(name, {"kind": "lines", "title": title, "x_label": x_label, "y_label": "MPJPE, mm (every frame)",
                    "series": series}, "760x460")
        return series

    def profile_points(prefix, values, label, text):
        """One sweep point per value, each through an EM profile with `text(value)` in it."""
        points = []
        for v in values:
            prof = os.path.join(fig_dir, f"profile-{prefix}-{label(v)}.toml")
            with open(prof, "w") as fh:
                fh.write(text(v))
            points.append(sweep(f"{prefix}-{label(v)}", ["--profile", prof]))
        return points

    drops = profile_points("drop", DROP_FRACTIONS, lambda f: f"{f:.2f}", lambda f: (
        f"burst_start_prob = {f / (BURST_LEN * (1.0 - f)):.6f}\nmean_burst_len = {BURST_LEN}\n"))
    drop_series = lines("fig-dropped-samples", f"MPJPE against dropped samples ({a.sweep_clips} Bandai test clips, 12 sensors)",
                        "sensor samples missing, % (bursts of 6 samples, plus out of range)", DROP_FRACTIONS, drops,
                        x_of=lambda r: 100.0 * r["missing_samples_frac"])
    metals = profile_points("metal", METAL_STRENGTHS, lambda m: f"{m:.0f}", lambda m: (
        f"metal_position = {METAL_POSITION}\nmetal_strength = {m}\n"))
    metal_series = lines("fig-metal", f"MPJPE against metal distortion ({a.sweep_clips} Bandai test clips, 12 sensors)",
                         f"induced moment per unit field, A m²/T (object at {METAL_POSITION} m from the emitter)",
                         METAL_STRENGTHS, metals)
    cals = [sweep(f"calibration-{mm:.0f}", ["--calibration-mm", str(mm), "--calibration-deg", str(deg)])
            for mm, deg in CALIBRATION_ERRORS]
    cal_series = lines("fig-calibration", f"MPJPE against calibration error ({a.sweep_clips} Bandai test clips, 12 sensors)",
                       "offset calibration error, mm per axis (and 0.4 x as many degrees)",
                       [mm for mm, _ in CALIBRATION_ERRORS], cals)
    return {"fig6": (os.path.basename(jj), acc), "drop": drop_series, "metal": metal_series, "calibration": cal_series}


def main():
    global EMPOSE, DATA_SHA, REMEASURE_DATA
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="motion directory with manifest.json")
    p.add_argument("--runs", required=True, help="where the comparison runs go")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--hidden", type=int, default=256, help="LSTM / MLP width of every model")
    p.add_argument("--clips", type=int, default=0, help="Bandai test clips evaluated (0: all)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "results.md"))
    p.add_argument("--jobs", type=int, default=1, help="trainings run side by side (threads each = threads / jobs)")
    p.add_argument("--subject-clips", type=int, default=40, help="Bandai test clips of Table 4")
    p.add_argument("--sweep-clips", type=int, default=10, help="Bandai test clips of each robustness point")
    p.add_argument("--measurements", default=os.path.join(ROOT, "docs", "results-data"),
                   help="committed measurement cache (JSON per measurement, keyed by the weights' SHA-256)")
    p.add_argument("--only", nargs="*", default=None, help="train only these runs (names), also those measured before")
    p.add_argument("--remeasure-data", action="store_true",
                   help="measure again every cached value of another import whose weights are here")
    p.add_argument("--no-train", action="store_true", help="train nothing: measure what is there or was measured")
    p.add_argument("--train-only", action="store_true", help="train the comparison runs, measure nothing")
    p.add_argument("--any-fine-tune", default=SHIPPED_ANY,
                   help="the any-subset fine-tune of the shipped lgd-rnn-12 (default: the shipped one)")
    p.add_argument("--empose", default=None, help="the empose binary (default: target/release/empose, built with --features train)")
    a = p.parse_args()
    EMPOSE = a.empose or EMPOSE
    DATA_SHA = hashlib.sha256(open(os.path.join(a.data, "manifest.json"), "rb").read()).hexdigest()
    REMEASURE_DATA = a.remeasure_data
    os.makedirs(a.runs, exist_ok=True)
    per_job = max(1, a.threads // a.jobs)
    os.makedirs(os.path.join(a.runs, "subjects"), exist_ok=True)
    for k in KNOWN_SUBJECTS + [UNSEEN_SUBJECT]:
        if not os.path.exists(subject_file(a.runs, k)):
            run(["sensors", "subject", "--seed", str(k), "--out", subject_file(a.runs, k)])
    known = ["--subjects"] + [subject_file(a.runs, k) for k in KNOWN_SUBJECTS]
    pending = []
    for name, sensors, flags in RUNS + [(n, s, f + known) for n, s, f in CROSS_SUBJECT]:
        out = os.path.join(a.runs, name)
        if os.path.exists(os.path.join(out, "weights.safetensors")) and os.path.exists(os.path.join(out, "state.json")):
            st = json.load(open(os.path.join(out, "state.json")))
            if st["step"] >= a.steps:
                continue
        if a.only is not None and name not in a.only:
            continue
        # A run measured by an earlier regeneration is not trained again unless named in --only.
        if not os.path.exists(out) and measured_before(a.measurements, name) and a.only is None:
            continue
        it = "4" if sensors == 12 else "2"
        cmd = ["train", "--sensors", str(sensors), "--data", a.data, "--out", out, "--steps", str(a.steps),
               "--rnn-hidden", str(a.hidden), "--mlp-hidden", str(a.hidden), "--baseline-hidden", str(2 * a.hidden),
               "--iterations", it, "--em"] + ([] if "--seed" in flags else ["--seed", "1"]) + [
               "--threads", str(per_job), "--validate-every", "0", "--validation-clips", "4",
               "--checkpoint-every", "250", "--resume"] + flags
        pending.append(cmd)
    if a.only:  # in the order asked for
        pending.sort(key=lambda cmd: a.only.index(cmd[cmd.index("--out") + 1].split(os.sep)[-1]))
    if a.no_train:
        pending = []
    procs = []
    while pending or procs:
        while pending and len(procs) < a.jobs:
            cmd = pending.pop(0)
            print("+ empose " + " ".join(cmd), file=sys.stderr, flush=True)
            procs.append(subprocess.Popen([EMPOSE] + cmd, stderr=subprocess.DEVNULL))
        for pr in list(procs):
            if pr.poll() is not None:
                if pr.returncode != 0:
                    sys.exit(f"training failed: {pr.args}")
                procs.remove(pr)
        time.sleep(2)
    if a.train_only:
        return

    models = [(name, os.path.join(a.runs, name)) for name, _, _ in RUNS]
    models += [("shipped lgd-rnn-12", os.path.join(ROOT, "assets/models/lgd-rnn-12")),
               ("shipped lgd-rnn-6", os.path.join(ROOT, "assets/models/lgd-rnn-6")),
               ("shipped lgd-rnn-12" + AS_RUN, os.path.join(ROOT, "assets/models/lgd-rnn-12")),
               ("shipped lgd-rnn-6" + AS_RUN, os.path.join(ROOT, "assets/models/lgd-rnn-6")),
               (ANY_FINE_TUNE, a.any_fine_tune)]
    models += [(f"lgd-rnn-{k}{RECIPE_BANDAI_ONLY}", os.path.join(a.runs, f"lgd-rnn-{k}{RECIPE_BANDAI_ONLY}")) for k in (6, 12)]
    # Each measurement is cached beside the runs, keyed by the weights it used.
    legacy_dir = os.path.join(a.runs, "measurements")

    def measured(key, ckpt, args):
        return measurement(a.measurements, legacy_dir, key, ckpt, args)

    manifest = json.load(open(os.path.join(a.data, "manifest.json")))
    all_cmu = [os.path.join(a.data, c["file"]) for c in manifest["clips"] if c["dataset"] == CMU]
    held_out = [os.path.join(a.data, c["file"]) for c in manifest["clips"]
                if c["dataset"] == CMU and c["split"] in ("test", "validation")]
    results, bench = {}, {}
    # A run neither trained here nor measured before is left out of this regeneration, and its row says so.
    missing = set()

    def trained(ckpt):
        if not os.path.exists(weights_of(ckpt)):
            return False
        state = os.path.join(ckpt, "state.json")  # a shipped checkpoint has none: it is done
        return not os.path.exists(state) or json.load(open(state))["step"] >= a.steps

    def available(name, ckpt):
        if trained(ckpt) or measured_before(a.measurements, name):
            return True
        missing.add(name)
        print(f"{name}: not trained, not measured before: left out", file=sys.stderr)
        return False

    for name, ckpt in models:
        if available(name, ckpt):
            measure_model(a, measured, (all_cmu, held_out), name, ckpt, results, bench)

    # Table 1: the optimisation baselines (`empose fit`), scored by the same eval code.
    prior = os.path.join(ROOT, "assets/priors/pose-gmm-32.safetensors")
    for method, sensors in FITS:
        name = f"{method}-{sensors}"
        base = ["eval", "--method", method, "--sensors", str(sensors), "--json", "--seed", "7", "--em"]
        results[(name, "bandai-em")] = measured(
            f"{name}-{a.clips}-em", prior, base + ["--data", a.data, "--dataset", BANDAI, "--clips", str(a.clips)])
        results[(name, "cmu-test")] = measured(f"{name}-cmu-test-em", prior, base + ["--data", a.data, "--dataset", CMU])
    vae = os.path.join(ROOT, PRIORS[-1][1])
    for sensors in (6, 12):
        name = f"pos-ori-{sensors}, VAE prior"
        base = ["eval", "--method", "pos-ori", "--sensors", str(sensors), "--prior", vae, "--prior-weight",
                str(VAE_WEIGHT), "--json", "--seed", "7", "--em"]
        results[(name, "bandai-em")] = measured(
            f"pos-ori-{sensors}-vae-{a.clips}-em", vae, base + ["--data", a.data, "--dataset", BANDAI, "--clips", str(a.clips)])
        results[(name, "cmu-test")] = measured(f"pos-ori-{sensors}-vae-cmu-test-em", vae,
                                               base + ["--data", a.data, "--dataset", CMU])

    # Table 4: subject 5, never seen in training, calibrated on a simulated calibration sequence.
    subjects_dir = os.path.join(a.runs, "subjects")
    rom = os.path.join(subjects_dir, "calibration-sequence.npz")
    cal_rec = os.path.join(subjects_dir, f"subject-{UNSEEN_SUBJECT}-calibration.npz")
    if not os.path.exists(cal_rec):
        run(["motion", "calibration", "--out", rom, "--force"])
        run(["simulate", "--motion", rom, "--sensors", "12", "--subject", subject_file(a.runs, UNSEEN_SUBJECT), "--em",
             "--seed", "11", "--out", cal_rec, "--force"], capture=True)
    calibrations = {}
    for how, flags in [("reference", []), ("blind", ["--blind"])]:
        out = os.path.join(subjects_dir, f"subject-{UNSEEN_SUBJECT}-{how}.toml")
        fitted = json.loads(run(["calibrate", "--recording", cal_rec, "--out", out, "--force", "--json"] + flags,
                                capture=True))["sensors"]
        calibrations[how] = (out, fitted)
    cross_rows = []
    for name, ckpt_or_method, sensors in (
            [(n, os.path.join(a.runs, n), s) for n, s, _ in CROSS_SUBJECT]
            + [(n, os.path.join(a.runs, n), int(n.split("-")[-1])) for n in ["lgd-rnn-6", "birnn-6", "lgd-rnn-12", "birnn-12"]]
            + [(f"pos-ori-{k}", "pos-ori", k) for k in (6, 12)]):
        if ckpt_or_method != "pos-ori" and not available(name, ckpt_or_method):
            continue
        cells = {}
        # A run of an earlier session is gone but measured: still a checkpoint, not a method.
        is_checkpoint = ckpt_or_method != "pos-ori"
        for how, (cal, _) in calibrations.items():
            base = (["eval", "--checkpoint", ckpt_or_method] + as_trained(ckpt_or_method) if is_checkpoint
                    else ["eval", "--method", ckpt_or_method, "--sensors", str(sensors)])
            args = base + ["--data", a.data, "--dataset", BANDAI, "--clips", str(a.subject_clips), "--json", "--seed",
                           "7", "--em", "--subject", subject_file(a.runs, UNSEEN_SUBJECT), "--calibration", cal]
            stamp = ckpt_or_method if is_checkpoint else prior
            cells[how] = measured(f"{name}-{a.subject_clips}-subject-{UNSEEN_SUBJECT}-{how}", stamp, args)
        cross_rows.append((name, sensors, cells))

    def speed(name, em):
        return bench[name]["offline_frames_per_s"] if name in bench else em["frames_per_s"]

    def pm(r, key):
        return f"{r[key]:.1f} ± {r['std'][key]:.1f}"

    def row(name):
        ideal, em, cmu = results[(name, "bandai")], results[(name, "bandai-em")], results[(name, "cmu-test")]
        b = bench[name]
        causal = "yes" if ideal["causal"] else "no"
        lat = b["causal_latency_ms"]
        lat = f"{lat['median']:.2f}" if lat else "—"
        return (f"| {name} | {ideal['sensors']} | {causal} | {pm(ideal, 'mpjpe_mm')} | {pm(ideal, 'pa_mpjpe_mm')} | "
                f"{pm(ideal, 'mpjae_deg')} | {pm(em, 'mpjpe_mm')} | {pm(em, 'pa_mpjpe_mm')} | {pm(em, 'mpjae_deg')} | "
                f"{em['jitter']:.0f} ({em['jitter'] / em['truth_jitter']:.1f}x) | {pm(cmu, 'mpjpe_mm')} | "
                f"{cmu['mpjpe_mm'] / em['mpjpe_mm']:.2f} | {b['offline_frames_per_s']:.0f} | {lat} |")

    head = ("| model | sensors | causal | MPJPE mm | PA-MPJPE mm | MPJAE ° | EM: MPJPE mm | EM: PA-MPJPE mm | "
            "EM: MPJAE ° | EM: jitter m/s³ (x truth) | CMU test, EM: MPJPE mm | CMU / Bandai | offline frames/s | "
            "causal ms/frame |\n|" + "---|" * 14)
    first = models[0][0]
    any_em = results[(first, "bandai-em")]
    cmu_test = results[(first, "cmu-test")]
    table1 = [
        "## Table 1: optimisation against learning",
        "",
        "`pos-ori` / `pos-only`: `empose fit` (docs/fit.md): every frame minimises L_r (Eq. 6, each term",
        "over its noise) plus the pose prior of assets/priors and a shape regulariser, by L-BFGS from the",
        "previous frame (causal), with the subject's calibrated offsets; `pos-only` matches positions alone.",
        "EM, paper protocol, mean ± standard deviation over frames; the learned rows are the shipped",
        "models. Frames/s on one thread (fit: the whole evaluation; learned: `bench infer`, offline).",
        "The synthetic sensors are made by the very body, placement and skinning the fit inverts, so",
        "here its model of the measurement is exact but for noise and calibration error: its lead over",
        "the learned models is not the paper's real-data order (docs/fit.md, \"What the numbers mean\").",
        "",
        "| method | sensors | Bandai MPJPE mm | PA-MPJPE mm | MPJAE ° | jitter (x truth) | CMU test MPJPE mm | frames/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in ([f"{m}-{s}" for m, s in FITS] + [f"pos-ori-{s}, VAE prior" for s in (6, 12)]
                 + ["shipped lgd-rnn-6", "shipped lgd-rnn-12", "shipped lgd-rnn-6" + AS_RUN,
                    "shipped lgd-rnn-12" + AS_RUN]):
        em, ct = results[(name, "bandai-em")], results[(name, "cmu-test")]
        table1.append(f"| {name} | {em['sensors']} | {pm(em, 'mpjpe_mm')} | {pm(em, 'pa_mpjpe_mm')} | "
                     f"{pm(em, 'mpjae_deg')} | {em['jitter']:.0f} ({em['jitter'] / em['truth_jitter']:.1f}x) | "
                     f"{pm(ct, 'mpjpe_mm')} | {speed(name, em):.0f} |")
    lines = [
        "# Results",
        "",
        "Generated by `scripts/results.py` (do not edit by hand) on the import of docs/motion.md (Bandai",
        "Namco and CMU in one manifest, CMU weighted 6 per frame) "
        + import_words()
        + f" (manifest SHA-256 {DATA_SHA[:12]}). Bandai: its test split",
        f"({a.clips or 'all'} clips, {results[(first, 'bandai')]['frames']} frames at 60 fps); CMU test: the "
        f"{cmu_test['sequences'] if 'sequences' in cmu_test else 5} CMU test clips",
        f"({cmu_test['all_frames']['frames']} frames). Each clip is worn by a random subject (seeded) whose offsets are",
        "removed by a simulated calibration (3 mm / 1.1° error). Ideal: virtual sensors only. EM: the EM",
        "tracker model of docs/em.md (physics, noise, drops); the paper protocol drops frames with any",
        f"sensor missing ({any_em['frames']} of {any_em['all_frames']['frames']} Bandai frames remain for the first model).",
        f"Jitter: mean third difference of the joints x fps³ (the truth's on these Bandai clips: {any_em['truth_jitter']:.0f}).",
        f"Comparison models: {a.steps} steps each (batch 16 x 32 frames, EM noise on, the authors' loss, no",
        f"augmentation), width {a.hidden} (baselines {2 * a.hidden}), seed 1 (the cross-dataset pairs also seed 2),",
        "same data and offsets. The shipped models",
        "are trained longer with the recipes of assets/models/README.md"
        + ("" if DATA_SHA != CURRENT_IMPORT_SHA else " on this import, since 2026-12-25 with the arms of other "
           "windows on half the windows (`train --arm-swap 0.5`; for 6 sensors `--arm-swap-intact` too: those windows "
           "lose no samples beyond the tracker's), chosen by the rule of docs/estimator.md, \"Recipes against recipes\"")
        + ", and (since 2026-12-21) on windows",
        "inside the anatomical limits from every clip (`train --quarantine frames`, the feet moved into their",
        "limits first: `--clamp-joints feet`); the comparison models under that rule, without the feet clamped"
        + (f" (the rows marked{STALE_MARK} were trained before it, with the quarantined clips left out whole)"
           if STALE else "") + ". The CMU figures are one draw of the subject per clip (seed 7), which",
        "on these few clips moves a score by up to 12 mm (docs/metrics.md). Speed: one thread of this 2-core VM,",
        "offline = a whole recording at once, causal = one frame in, one pose out (`bench infer`, run on a",
        "quiet machine). The fits' frames/s come from their evaluation runs. Every figure x ± y is the mean and the standard deviation over the scored frames",
        "(the paper's ±). Every learned row runs as the paper's models do, each frame reporting its own",
        "shape and running the learned gradient steps it was trained with, each in full, the learned estimate alone",
        "(`eval --per-frame-shape --no-backtrack --no-refit --lgd-steps N`), except the rows \"shipped ... as run\": the",
        "shipped models as `empose` runs them by default, the shape pooled causally over the sequence, each checkpoint's",
        "own inference steps, each step taken only as far as it does not raise L_r (docs/estimator.md, \"The shape, pooled",
        "over the sequence\", \"Backtracking\"), and (since 2026-12-25, fifth session) the frames whose estimate puts a",
        "sensor further from its reading than the checkpoint's gate fitted to the sensors (docs/fit.md, \"Refitting only",
        "where the learned estimate disagrees with its sensors\"; their speed columns are `bench infer`'s, the learned",
        "estimate alone). Their speed columns come from",
        "another run than the rows above them (same weights for 12 sensors), so the difference there is",
        "the host's: pooling adds a running mean of the shape per frame, backtracking an evaluation of L_r",
        "per step and one per rejected try; the 6-sensor model's third learned step adds one more step's work.",
        "",
    ] + table1 + prior_section(a, measured) + [
        "",
        "## Table 2: architectures",
        "",
        head,
    ]
    def gap(name, columns):
        return f"| {name} | " + " | ".join(["not in this regeneration"] + ["—"] * (columns - 2)) + " |"

    for name in ["resnet-6", "birnn-6", "lgd-rnn-6", "resnet-12", "birnn-12", "lgd-rnn-12",
                 "shipped lgd-rnn-6", "shipped lgd-rnn-12", "shipped lgd-rnn-6" + AS_RUN, "shipped lgd-rnn-12" + AS_RUN]:
        lines.append(gap(name, 14) if name in missing else row(name))
    lines += ["", "## Table 3: ablations (12 sensors, same budget as lgd-rnn-12 above)", "",
              "no-rnn: per-frame MLP initialiser (frame-wise LGD). pos-only / ori-only: one modality, in the input and",
              "in L_r. no-offsets: trained on skin sensors, the calibrated offsets still taken out at test (this",
              "project's pipeline). no-t / no-rt, as the paper defines them: trained with the offsets' translations",
              "zero (only the calibrated rotations taken out at test), and trained on the skin with the raw",
              "readings fed in (nothing taken out at test). gate: the learned temporal gate (docs/estimator.md).",
              "Every row is tested on sensors worn with real offsets.", "", head]
    for name in ["lgd-rnn-12", "ablation-no-rnn-12", "ablation-pos-only-12", "ablation-ori-only-12",
                 "ablation-no-offsets-12", "ablation-no-t-12", "ablation-no-rt-12", "ablation-gate-12"]:
        lines.append(gap(name, 14) if name in missing else row(name))
    def cal_summary(fitted):
        t = [x["translation_error_mm"] for x in fitted]
        r = [x["rotation_error_deg"] for x in fitted]
        return f"{sum(t) / len(t):.1f} mm / {sum(r) / len(r):.2f}° mean, {max(t):.1f} mm / {max(r):.2f}° worst"
    lines += [
        "",
        "## Table 4: an unseen subject",
        "",
        f"Trained on the offsets of subjects {', '.join(map(str, KNOWN_SUBJECTS))} only (`--subjects`, one per sequence;",
        "`empose sensors subject --seed k`), tested on subject 5, whose offsets no model saw, as the paper's",
        "Sec. 6.4. Subject 5's offsets come from `empose calibrate` on a simulated EM recording of the",
        "calibration sequence (`empose motion calibration`: a T-pose, then head and limb rotations),",
        "against its reference poses, or blind. Calibration error per sensor against the worn offsets:",
        f"reference {cal_summary(calibrations['reference'][1])}; blind {cal_summary(calibrations['blind'][1])}.",
        "Beside them the Table 2 models, trained on a new random subject every sequence, and the",
        f"pos+ori fit. Bandai test ({a.subject_clips} clips), EM, paper protocol, MPJPE / PA-MPJPE mm, mean ± std over frames.",
        "",
        "| model | sensors | trained on | reference calibration | blind calibration |",
        "|---|---|---|---|---|",
    ]
    for name, sensors, cells in cross_rows:
        trained = ("subjects 1-4" if "subjects" in name else "—" if name.startswith("pos-ori") else "random subjects")
        ref, blind = cells["reference"], cells["blind"]
        lines.append(f"| {name} | {sensors} | {trained} | {pm(ref, 'mpjpe_mm')} / {pm(ref, 'pa_mpjpe_mm')} | "
                     f"{pm(blind, 'mpjpe_mm')} / {pm(blind, 'pa_mpjpe_mm')} |")
    left_out = [n for n, _, _ in CROSS_SUBJECT if n in missing]
    if left_out:
        lines += ["", f"Not in this regeneration (not trained, not measured before): {', '.join(left_out)}."]
    lines += [
        "",
        "## Cross-dataset: motion from a studio the model never saw",
        "",
        "LGD-RNN trained on Bandai Namco alone (`--dataset bandai-namco`) against the same budget on both",
        "datasets, each with seeds 1 and 2; the shipped recipes trained on Bandai Namco alone",
        f"(`lgd-rnn-N{RECIPE_BANDAI_ONLY}`: assets/models/README.md, `--dataset bandai-namco` in every stage,",
        "seed 2, the seed both shipped with then; lgd-rnn-12 ships its seed 1 since), and the shipped models;",
        "EM, MPJPE / PA-MPJPE in mm, mean ± std",
        f"over frames. Held-out CMU: the {len(held_out)} CMU clips of its test and validation splits, which no model",
        f"trained on, each worn by {HELD_OUT_WEARERS} subjects (seed 7); CMU test: those of the test split, one",
        f"subject each (seed 7). All CMU: the {len(all_cmu)} CMU clips, one subject each (the with-CMU models",
        "trained on the windows of its train split inside the anatomical limits, so \"all CMU\" holds clips",
        "they trained on; the held-out columns do not, but the shipped models were chosen by rules that read",
        "the validation clips).",
        "",
        "| model | sensors | Bandai test | held-out CMU | CMU test | all CMU | held-out / Bandai | CMU test / Bandai |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in [n + r for n in CROSS_DATASET for r in (("", AS_RUN) if n.startswith("shipped") else ("",))]:
        if name in missing:
            lines.append(gap(name, 8))
            continue
        bd, ct, ca = results[(name, "bandai-em")], results[(name, "cmu-test")], results[(name, "cmu-all")]
        ho = results[(name, "cmu-held-out")]
        lines.append(f"| {name} | {bd['sensors']} | {pm(bd, 'mpjpe_mm')} / {pm(bd, 'pa_mpjpe_mm')} | "
                     f"{pm(ho, 'mpjpe_mm')} / {pm(ho, 'pa_mpjpe_mm')} | "
                     f"{pm(ct, 'mpjpe_mm')} / {pm(ct, 'pa_mpjpe_mm')} | {pm(ca, 'mpjpe_mm')} / {pm(ca, 'pa_mpjpe_mm')} | "
                     f"{ho['mpjpe_mm'] / bd['mpjpe_mm']:.2f} | {ct['mpjpe_mm'] / bd['mpjpe_mm']:.2f} |")
    lines.append("")
    lines += subset_section(a, measured, results, dict(models), missing)
    lines += figure_section(a, figures(a, measured, dict(models), prior, manifest))
    lines = mark_stale(lines)
    tmp = a.out + ".tmp"
    with open(tmp, "w") as f:
        f.write("\n".join(lines))
    os.replace(tmp, a.out)
    with open(os.path.join(a.measurements, "runs.json.tmp"), "w") as f:
        done = [n for n, _, _ in RUNS + CROSS_SUBJECT] + [ANY_FINE_TUNE]
        json.dump({"measured": sorted(n for n in done if n not in missing)}, f, indent=1)
    os.replace(os.path.join(a.measurements, "runs.json.tmp"), os.path.join(a.measurements, "runs.json"))
    with open(os.path.join(a.runs, "results.json"), "w") as f:
        json.dump({f"{k[0]} {k[1]}": v for k, v in results.items()}, f, indent=1)
    print(f"wrote {a.out}", file=sys.stderr)


def mark_stale(lines):
    """Marks every table row whose figures include a measurement that was not measured again (its weights
    gone): of an earlier MEASURE_VERSION (STALE_MARK), or on the body before its symmetric skin weights
    (BODY_MARK); and says so under the title."""
    # The measurements a row of run N is made of: N-<clips>[-em], N-cmu-test-em, N-cmu-all-em, N-bench,
    # N-<clips>-subject-<k>-<how>, N-<clips>-em-<subset>; a sweep's are sweep-<what>-<point>-N-<clips>.
    own = re.compile(r"^-(\d+(-em)?|cmu-(test|all)-em|bench|\d+-subject-\d+-\w+|\d+-em-(preset|random)-\d+)$")

    def among(cell, keys):
        cell = cell.strip()
        if cell.endswith(")") and "(" in cell:  # a sweep's method, "BiRNN (birnn-12)"
            run_name = cell[cell.rindex("(") + 1:-1].replace(" ", "_")
            return any(k.startswith("sweep-") and re.search(f"-{re.escape(run_name)}-\\d+$", k) for k in keys)
        key = cell.replace(" ", "_")
        return any(k.startswith(key) and own.match(k[len(key):]) for k in keys)
    out = []
    for line in lines:
        cells = line.split(" | ")
        if line.startswith("| ") and len(cells) > 2:
            for mark, keys in ((STALE_MARK, STALE), (BODY_MARK, OTHER_BODY), (DATA_MARK, OTHER_DATA)):
                if keys and among(cells[0][2:], keys):
                    cells[0] += mark
            line = " | ".join(cells)
        out.append(line)
    notes = []
    if STALE:
        notes += ["**" + STALE_MARK.strip() + "**: measured before 2026-12-21's fix of the fixed joints (the "
                  "estimator and the fit wrote the open model's hip joints at zero instead of their T-pose "
                  "rotations, which put every knee and ankle 40-80 mm off: docs/estimator.md, \"The fixed "
                  "joints\"); these runs' weights are gone from the machine that regenerated this document, so "
                  "they were not measured again, and they were trained with the wrong hip joints too. Not "
                  "comparable with the unmarked rows.", ""]
    if OTHER_BODY:
        notes += ["**" + BODY_MARK.strip() + "**: trained and measured on the open body before its skin weights "
                  "were made left-right symmetric (2026-12-24, docs/body-model.md: the shin sensors moved by "
                  "0.5-1.8 mm and 0.4-1.0° on average on Bandai clips, 0.5-2.9 mm and 0.4-1.3° on CMU's); these runs' weights "
                  "are gone from the machine that regenerated this document, so they were not measured again. "
                  "The unmarked rows are measured on the body shipped now (its skin weights and, since "
                  "2026-12-24's second export, its skeleton symmetric).", ""]
    if OTHER_DATA:
        old = all(sha == OLD_IMPORT_SHA for sha in OTHER_DATA.values())
        what = ("the import made before 2026-12-24's steady twist repair (docs/estimator.md, \"The import "
                "changed\"), on which the trained models among them were trained too" if old
                else "the import made before 2026-12-24's split repair (docs/motion.md, \"Split\": two CMU clips "
                "in other splits)" if all(sha == STEADY_IMPORT_SHA for sha in OTHER_DATA.values())
                else "another import")
        notes += ["**" + DATA_MARK.strip() + "**: measured on " + what + "; their weights are unchanged (or gone "
                  "from this machine), so they were not measured again (`--remeasure-data` does where the weights "
                  "are here; a comparison model is made comparable only by training it again). The unmarked rows "
                  "are measured on the import named above.", ""]
    return out[:2] + notes + out[2:]


def import_words():
    """Which import the document is measured on, in words, for its header."""
    if DATA_SHA == OLD_IMPORT_SHA:
        return "as made before 2026-12-24's steady twist repair (docs/estimator.md, \"The import changed\")"
    if DATA_SHA == STEADY_IMPORT_SHA:
        return "as made after 2026-12-24's steady twist repair and before the split's repair"
    return "as made since 2026-12-24's split repair (docs/motion.md, \"Split\")"


def prior_section(a, measured):
    """Issue 13, item 1: Table 1's pose prior, the mixture against the VAE, on the validation clips
    (where the choice is made, so that the test clips stay unseen by it)."""
    out = [
        "",
        "### The pose prior: mixture or VAE",
        "",
        "`empose eval --method pos-ori --prior FILE --prior-weight W --split validation`, EM, seed 7,",
        f"paper protocol: Bandai, the first {PRIOR_CLIPS} validation clips; CMU, its validation clips. MPJPE / PA-MPJPE mm /",
        "MPJAE °, mean over frames. The mixture's weight was chosen for it (docs/fit.md); the VAE's energy",
        "is sharper, so it was measured at that weight and at a lower one. The VAE row of the table above",
        f"uses weight {VAE_WEIGHT}. Which one the fits use, and why: docs/fit.md.",
        "",
        "| prior | lambda_p | Bandai, 12 | Bandai, 6 | CMU, 12 | CMU, 6 |",
        "|---|---|---|---|---|---|",
    ]
    for label, path, weight in PRIORS:
        path = os.path.join(ROOT, path)
        cells = []
        for dataset, clips in ((BANDAI, PRIOR_CLIPS), (CMU, 0)):
            for sensors in (12, 6):
                tag = "gmm" if "mixture" in label else "vae"
                args = ["eval", "--method", "pos-ori", "--sensors", str(sensors), "--prior", path, "--prior-weight",
                        str(weight), "--data", a.data, "--dataset", dataset, "--split", "validation", "--clips",
                        str(clips), "--json", "--seed", "7", "--em"]
                r = measured(f"prior-{tag}-{weight}-{dataset}-validation-{clips or 'all'}-{sensors}", path, args)
                cells.append(f"{r['mpjpe_mm']:.1f} / {r['pa_mpjpe_mm']:.1f} / {r['mpjae_deg']:.1f}")
        out.append(f"| {label} | {weight} | " + " | ".join(cells) + " |")
    return out


def subset_section(a, measured, results, checkpoints, missing):
    """Issue 13, item 6: one LGD-RNN trained on random sensor subsets against the dedicated 6- and
    12-sensor models, per subset size (EM, Bandai test, paper protocol over the sensors worn)."""
    def em(name, flags, key):
        if not flags:
            return results[(name, "bandai-em")]
        args = ["eval", "--checkpoint", checkpoints[name], "--data", a.data, "--dataset", BANDAI, "--clips",
                str(a.clips), "--json", "--seed", "7", "--em"] + as_trained(checkpoints[name]) + flags
        return measured(f"{name}-{a.clips}-em-{key}", checkpoints[name], args)

    def pm(r):
        return f"{r['mpjpe_mm']:.1f} ± {r['std']['mpjpe_mm']:.1f}"

    out = [
        "## One model for any sensor subset",
        "",
        "LGD-RNN for the 12 sensors trained with a random subset of them worn in each sequence (`train",
        "--subsets 6`: a quarter of the sequences keep all 12, a quarter the paper's 6-sensor preset, the",
        "rest a random 6 to 11, the back sensor, the anchor, always among them; the others missing",
        "throughout), against the dedicated models, per sensors worn (`eval --sensors-worn 6` for the",
        "preset, `--random-sensors K` for a random K per clip, the same K for every model). The dedicated",
        "12-sensor model is given the same subsets (the sensors left off missing); the 6-sensor one can",
        f"only run on its preset. Bandai test ({a.clips} clips), EM, MPJPE mm, mean ± std over the frames",
        "with every worn sensor present. Ratio: the any-subset model over the dedicated one.",
        "",
    ]
    shipped = os.path.abspath(a.any_fine_tune) == os.path.abspath(SHIPPED_ANY)
    pairs = [("comparison runs", "lgd-rnn-any-12", "lgd-rnn-12", "lgd-rnn-6", f"{a.steps} steps each, as Table 2"),
             ("shipped models" if shipped else "fine-tune of the shipped lgd-rnn-12", ANY_FINE_TUNE,
              "shipped lgd-rnn-12", "shipped lgd-rnn-6",
              "the any-subset model fine-tuned from the shipped lgd-rnn-12 with `--subsets 6`, "
              + ("shipped as assets/models/lgd-rnn-any-12, recipe in assets/models/README.md" if shipped
                 else "not shipped, recipe in docs/estimator.md; made from the lgd-rnn-12 shipped before "
                 "2026-12-21, compared here with the models shipped since"))]
    verdicts = []
    for label, any_name, d12, d6, note in pairs:
        if any(n in missing or n not in checkpoints for n in (any_name, d12, d6)):
            out += [f"{label}: not in this regeneration.", ""]
            continue
        prefix = any_name.replace(" ", "_") + "-"
        old_mark = next((m for m, keys in ((STALE_MARK, STALE), (BODY_MARK, OTHER_BODY))
                         if any(k.startswith(prefix) for k in keys)), "")
        mark = old_mark + ", its figures not comparable with the dedicated models'" if old_mark else ""
        out += [f"**{label}**{mark} ({note}):", "",
                "| sensors worn | any-subset | dedicated 12 | dedicated 6 | ratio |", "|---|---|---|---|---|"]
        rows = [("all 12", [], "all", True, False)] + [
            (f"random {k}", ["--random-sensors", str(k)], f"random-{k}", True, False) for k in (11, 10, 9, 8, 7, 6)]
        rows.insert(1, ("6-sensor preset", ["--sensors-worn", "6"], "preset-6", True, True))
        ratios = {}
        for title, flags, key, with12, with6 in rows:
            mine = em(any_name, flags, key)
            twelve = em(d12, flags, key)
            six = results[(d6, "bandai-em")] if with6 else None
            dedicated = six if with6 else twelve
            ratio = mine["mpjpe_mm"] / dedicated["mpjpe_mm"]
            ratios[key] = ratio
            out.append(f"| {title} | {pm(mine)} | {pm(twelve)} | {pm(six) if six else '—'} | {ratio:.2f} |")
        ok = ratios["all"] <= 1.1 and ratios["preset-6"] <= 1.1
        verdicts.append((label + old_mark, ratios["all"], ratios["preset-6"], ok))
        out.append("")
    out.append("Within 10% of both dedicated models is the condition to ship it (issue 13, item 6):")
    out.append("")
    for label, r12, r6, ok in verdicts:
        out.append(f"{label}: {100 * (r12 - 1):+.1f}% against the dedicated 12-sensor model on all 12, "
                   f"{100 * (r6 - 1):+.1f}% against the dedicated 6-sensor model on its preset: "
                   + ("within 10% of both." if ok else "not within 10% of both."))
    out.append("")
    return out


def figure_section(a, fig):
    """The figures' part of docs/results.md: each PNG, what it shows, its values."""
    clip, acc = fig["fig6"]
    worst = max(acc, key=lambda x: x["median_pos_mm"])
    best = min(acc, key=lambda x: x["median_pos_mm"])
    out = [
        "## Figures",
        "",
        "Made by this script: `empose plot` draws each chart from its JSON (kept in the runs folder),",
        "`empose render` the bodies.",
        "",
        "### Fig. 6: EM accuracy per sensor",
        "",
        f"{clip} (arms raised overhead and lowered, the nearest to jumping jacks in the data), 12 sensors",
        "through the EM tracker model; per sensor the median error of the EM reading against the clean",
        "sensor after a rigid alignment of the two tracks (`empose accuracy`, paper Sec. 6.1).",
        f"Best {best['name']} ({best['median_pos_mm']:.1f} mm), worst {worst['name']} ({worst['median_pos_mm']:.1f} mm);",
        "the emitter is worn on the lower back (docs/em.md: the error grows with the distance from it).",
        "",
        "![EM accuracy per sensor](img/fig6-em-accuracy.png)",
        "",
        "### Fig. 7: hard poses, estimate next to truth",
        "",
        "CMU 001_14 (validation split: climbing, jumping down, dangling, the legs pushing off), EM,",
        "the shipped models run causally; truth grey, estimate coloured by per-joint error (red at",
        "100 mm), front view above side view, 8 frames evenly over the clip. 12 sensors, then 6:",
        "",
        "![12 sensors](img/fig7-12.png)",
        "",
        "![6 sensors](img/fig7-6.png)",
        "",
        "### Robustness: dropped samples, metal, calibration error",
        "",
        f"{a.sweep_clips} Bandai test clips, EM, 12 sensors, one fault at a time; MPJPE over every frame",
        "(the paper protocol would drop the frames the fault touches). LGD-RNN is the shipped model run",
        "causally, BiRNN the Table 2 run (offline), pos+ori the Table 1 fit (causal).",
        "",
        "![dropped samples](img/fig-dropped-samples.png)",
        "",
        "![metal](img/fig-metal.png)",
        "",
        "![calibration error](img/fig-calibration.png)",
        "",
    ]
    for key, title, unit in [("drop", "samples missing", "%"), ("metal", "metal strength", "A m²/T"),
                             ("calibration", "calibration error", "mm")]:
        series = fig[key]
        xs = series[0]["x"]
        out.append(f"| MPJPE mm at {title} ({unit}) | " + " | ".join(f"{x:.3g}" for x in xs) + " |")
        out.append("|---|" + "---|" * len(xs))
        for sr in series:
            vals = " | ".join(f"{y:.1f}" if y is not None else "—" for y in sr["y"])
            xs_own = "" if sr["x"] == xs else " (x: " + ", ".join(f"{x:.3g}" for x in sr["x"]) + ")"
            out.append(f"| {sr['name']}{xs_own} | {vals} |")
        out.append("")
    return out


if __name__ == "__main__":
    main()
