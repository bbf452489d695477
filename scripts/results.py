#!/usr/bin/env python3
"""Results tables of docs/results.md, from one script (issue 5, item 6; issue 11, item 8).

Trains the comparison models of Table 2 (ResNet, BiRNN, LGD-RNN; 6 and 12
sensors), the Table 3 ablations that apply (no RNN, positions only,
orientations only, no offset augmentation, the temporal gate) and the
cross-dataset models (LGD-RNN trained on Bandai Namco alone), all with the same
budget on one import of both datasets, then evaluates them and the shipped
models on the Bandai test split with and without the EM tracker model, on the
CMU test clips, and (cross-dataset) on all CMU clips, and writes the tables.

  source <(scripts/install-libtorch.sh --env)
  cargo build --release -p empose-cli --features train
  python3 scripts/results.py --data data/motion --runs runs/results --steps 1500 --jobs 2

Runs that already have a checkpoint are not retrained (delete them to redo).
"""
import argparse
import json
import os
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
    ("ablation-gate-12", 12, ["--arch", "lgd-rnn", "--gate"]),
    ("lgd-rnn-6-bandai-only", 6, ["--arch", "lgd-rnn", "--dataset", "bandai-namco"]),
    ("lgd-rnn-12-bandai-only", 12, ["--arch", "lgd-rnn", "--dataset", "bandai-namco"]),
]
FITS = [("pos-ori", 6), ("pos-only", 6), ("pos-ori", 12), ("pos-only", 12)]
BANDAI, CMU = "bandai-namco", "cmu-iclone"


def main():
    global EMPOSE
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="motion directory with manifest.json")
    p.add_argument("--runs", required=True, help="where the comparison runs go")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--hidden", type=int, default=256, help="LSTM / MLP width of every model")
    p.add_argument("--clips", type=int, default=0, help="Bandai test clips evaluated (0: all)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "results.md"))
    p.add_argument("--jobs", type=int, default=1, help="trainings run side by side (threads each = threads / jobs)")
    p.add_argument("--empose", default=None, help="the empose binary (default: target/release/empose, built with --features train)")
    a = p.parse_args()
    EMPOSE = a.empose or EMPOSE
    os.makedirs(a.runs, exist_ok=True)
    per_job = max(1, a.threads // a.jobs)
    pending = []
    for name, sensors, flags in RUNS:
        out = os.path.join(a.runs, name)
        if os.path.exists(os.path.join(out, "weights.safetensors")) and os.path.exists(os.path.join(out, "state.json")):
            st = json.load(open(os.path.join(out, "state.json")))
            if st["step"] >= a.steps:
                continue
        it = "4" if sensors == 12 else "2"
        cmd = ["train", "--sensors", str(sensors), "--data", a.data, "--out", out, "--steps", str(a.steps),
               "--rnn-hidden", str(a.hidden), "--mlp-hidden", str(a.hidden), "--baseline-hidden", str(2 * a.hidden),
               "--iterations", it, "--em", "--seed", "1", "--threads", str(per_job), "--validate-every", "0",
               "--validation-clips", "4", "--checkpoint-every", "250", "--resume"] + flags
        pending.append(cmd)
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

    models = [(name, os.path.join(a.runs, name)) for name, _, _ in RUNS]
    models += [("shipped lgd-rnn-12", os.path.join(ROOT, "assets/models/lgd-rnn-12")),
               ("shipped lgd-rnn-6", os.path.join(ROOT, "assets/models/lgd-rnn-6"))]
    # Each measurement is cached beside the runs, keyed by the weights it used.
    cache_dir = os.path.join(a.runs, "measurements")
    os.makedirs(cache_dir, exist_ok=True)

    def measured(key, ckpt, args):
        path = os.path.join(cache_dir, key.replace(" ", "_") + ".json")
        # A checkpoint's weights, or for an optimisation baseline its pose prior, date the measurement.
        stamp = os.path.getmtime(os.path.join(ckpt, "weights.safetensors") if os.path.isdir(ckpt) else ckpt)
        if os.path.exists(path) and os.path.getmtime(path) > stamp:
            return json.load(open(path))
        value = json.loads(run(args, capture=True))
        with open(path + ".tmp", "w") as f:
            json.dump(value, f)
        os.replace(path + ".tmp", path)
        return value

    manifest = json.load(open(os.path.join(a.data, "manifest.json")))
    all_cmu = [os.path.join(a.data, c["file"]) for c in manifest["clips"] if c["dataset"] == CMU]
    results, bench = {}, {}
    for name, ckpt in models:
        for em in (False, True):
            args = ["eval", "--checkpoint", ckpt, "--data", a.data, "--dataset", BANDAI, "--clips", str(a.clips),
                    "--json", "--seed", "7"] + (["--em"] if em else [])
            results[(name, "bandai-em" if em else "bandai")] = measured(
                f"{name}-{a.clips}{'-em' if em else ''}", ckpt, args)
        args = ["eval", "--checkpoint", ckpt, "--data", a.data, "--dataset", CMU, "--json", "--seed", "7", "--em"]
        results[(name, "cmu-test")] = measured(f"{name}-cmu-test-em", ckpt, args)
        if name.startswith("lgd-rnn") or name.startswith("shipped"):
            args = ["eval", "--checkpoint", ckpt, "--data"] + all_cmu + ["--json", "--seed", "7", "--em"]
            results[(name, "cmu-all")] = measured(f"{name}-cmu-all-em", ckpt, args)
        bench[name] = measured(f"{name}-bench", ckpt, ["bench", "infer", "--checkpoint", ckpt, "--json"])

    # Table 1: the optimisation baselines (`empose fit`), scored by the same eval code.
    prior = os.path.join(ROOT, "assets/priors/pose-gmm-32.safetensors")
    for method, sensors in FITS:
        name = f"{method}-{sensors}"
        base = ["eval", "--method", method, "--sensors", str(sensors), "--json", "--seed", "7", "--em"]
        results[(name, "bandai-em")] = measured(
            f"{name}-{a.clips}-em", prior, base + ["--data", a.data, "--dataset", BANDAI, "--clips", str(a.clips)])
        results[(name, "cmu-test")] = measured(f"{name}-cmu-test-em", prior, base + ["--data", a.data, "--dataset", CMU])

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
    for name in [f"{m}-{s}" for m, s in FITS] + ["shipped lgd-rnn-6", "shipped lgd-rnn-12"]:
        em, ct = results[(name, "bandai-em")], results[(name, "cmu-test")]
        table1.append(f"| {name} | {em['sensors']} | {pm(em, 'mpjpe_mm')} | {pm(em, 'pa_mpjpe_mm')} | "
                     f"{pm(em, 'mpjae_deg')} | {em['jitter']:.0f} ({em['jitter'] / em['truth_jitter']:.1f}x) | "
                     f"{pm(ct, 'mpjpe_mm')} | {speed(name, em):.0f} |")
    lines = [
        "# Results",
        "",
        "Generated by `scripts/results.py` (do not edit by hand) on the import of docs/motion.md (Bandai",
        "Namco and CMU in one manifest, CMU weighted 6 per frame). Bandai: its test split",
        f"({a.clips or 'all'} clips, {results[(first, 'bandai')]['frames']} frames at 60 fps); CMU test: the "
        f"{cmu_test['sequences'] if 'sequences' in cmu_test else 5} CMU test clips",
        f"({cmu_test['all_frames']['frames']} frames). Each clip is worn by a random subject (seeded) whose offsets are",
        "removed by a simulated calibration (3 mm / 1.1° error). Ideal: virtual sensors only. EM: the EM",
        "tracker model of docs/em.md (physics, noise, drops); the paper protocol drops frames with any",
        f"sensor missing ({any_em['frames']} of {any_em['all_frames']['frames']} Bandai frames remain for the first model).",
        f"Jitter: mean third difference of the joints x fps³ (the truth's on these Bandai clips: {any_em['truth_jitter']:.0f}).",
        f"Comparison models: {a.steps} steps each (batch 16 x 32 frames, EM noise on, the authors' loss, no",
        f"augmentation), width {a.hidden} (baselines {2 * a.hidden}), seed 1, same data and offsets. The shipped models",
        "are trained longer with the recipe of assets/models/README.md. Speed: one thread of this 2-core VM,",
        "offline = a whole recording at once, causal = one frame in, one pose out. Every figure x ± y is",
        "the mean and the standard deviation over the scored frames (the paper's ±).",
        "",
    ] + table1 + [
        "",
        "## Table 2: architectures",
        "",
        head,
    ]
    for name in ["resnet-6", "birnn-6", "lgd-rnn-6", "resnet-12", "birnn-12", "lgd-rnn-12",
                 "shipped lgd-rnn-6", "shipped lgd-rnn-12"]:
        lines.append(row(name))
    lines += ["", "## Table 3: ablations (12 sensors, same budget as lgd-rnn-12 above)", "", head]
    for name in ["lgd-rnn-12", "ablation-no-rnn-12", "ablation-pos-only-12", "ablation-ori-only-12",
                 "ablation-no-offsets-12", "ablation-gate-12"]:
        lines.append(row(name))
    lines += [
        "",
        "## Cross-dataset: motion from a studio the model never saw",
        "",
        "LGD-RNN trained on Bandai Namco alone (`--dataset bandai-namco`) against the same budget on both",
        f"datasets, and the shipped models; EM, MPJPE / PA-MPJPE in mm. All CMU: the {len(all_cmu)} CMU clips",
        "(the with-CMU models trained on the unquarantined ones of the train split).",
        "",
        "| model | sensors | Bandai test | CMU test | all CMU | CMU test / Bandai |",
        "|---|---|---|---|---|---|",
    ]
    for name in ["lgd-rnn-6-bandai-only", "lgd-rnn-6", "shipped lgd-rnn-6", "lgd-rnn-12-bandai-only", "lgd-rnn-12",
                 "shipped lgd-rnn-12"]:
        bd, ct, ca = results[(name, "bandai-em")], results[(name, "cmu-test")], results[(name, "cmu-all")]
        lines.append(f"| {name} | {bd['sensors']} | {bd['mpjpe_mm']:.1f} / {bd['pa_mpjpe_mm']:.1f} | "
                     f"{ct['mpjpe_mm']:.1f} / {ct['pa_mpjpe_mm']:.1f} | {ca['mpjpe_mm']:.1f} / {ca['pa_mpjpe_mm']:.1f} | "
                     f"{ct['mpjpe_mm'] / bd['mpjpe_mm']:.2f} |")
    lines.append("")
    tmp = a.out + ".tmp"
    with open(tmp, "w") as f:
        f.write("\n".join(lines))
    os.replace(tmp, a.out)
    with open(os.path.join(a.runs, "results.json"), "w") as f:
        json.dump({f"{k[0]} {k[1]}": v for k, v in results.items()}, f, indent=1)
    print(f"wrote {a.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
