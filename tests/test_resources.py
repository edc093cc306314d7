"""Every rule asks for its threads, memory and time (config ``resources:``), scaled by
the work of its job; a rule without them fails here.

The workflow half reads what real Snakemake dry-runs say each job asks for, on CI's
dataset in both execution modes and on the demo, with no default resources at all (a
rule that names none shows only ``tmpdir``).
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from forcelabel.config import default_settings, load_settings
from forcelabel.resources import LOCAL, RULES, SCOPE, THREADED, job_resources, measured, sweep_ksteps, threads

REPO = Path(__file__).resolve().parents[1]
TWO_MESHES = REPO / ".test" / "two-meshes"

#: Rules that run nothing (targets): never submitted, so they need no resources.
TARGETS = {"all", "all_points", "train", "optimise"}


@pytest.fixture
def settings():
    """The complete default settings (docs/method.md's values)."""
    return default_settings()


# ------------------------------------------------------------------ the pure model


def test_sweep_steps_are_the_candidates_times_the_duration(settings):
    # docs/method.md: 25 coarse + 20 fine candidates, 1 s at 1 ms: 45 000 steps
    assert sweep_ksteps(settings) == 45.0
    two = load_settings(TWO_MESHES / "config.yaml")
    assert sweep_ksteps(two) == pytest.approx((5 + 4) * 300 / 1000)


def test_a_shard_job_grows_with_its_samples_and_their_sweep(settings):
    c = settings.resources.label_shard
    n, cores = 64, settings.resources.threads
    mem, s = measured(settings, "label_shard", n)
    assert mem == c.mem_mb  # the asset cache is emptied after each sample
    assert s == pytest.approx(c.s + n * (c.s_per_sample + c.cpu_s_per_kstep * 45.0 / cores))
    # twice the samples: twice the per-sample time; half the steps: half the sweep's
    _, s2 = measured(settings, "label_shard", 2 * n)
    assert s2 - c.s == pytest.approx(2 * (s - c.s))
    short = settings.updated({"scene": {"duration_s": 0.5}})
    _, s_half = measured(short, "label_shard", n)
    assert s_half == pytest.approx(c.s + n * (c.s_per_sample + c.cpu_s_per_kstep * 22.5 / cores))
    # more threads share the sweep's CPU time
    eight = settings.updated({"resources": {"threads": 8}})
    assert threads(eight, "label_shard") == 8
    _, s8 = measured(eight, "label_shard", n)
    assert s8 == pytest.approx(c.s + n * (c.s_per_sample + c.cpu_s_per_kstep * 45.0 / 8))


def test_the_request_is_the_measure_times_the_margin_in_whole_units(settings):
    for rule in RULES:
        for n in (1, 64, 100_000):
            mem, s = measured(settings, rule, n)
            req = job_resources(settings, rule, n)
            margin = settings.resources.margin
            assert req.mem_mb == math.ceil(margin * mem), rule
            limit = 3 * settings.decompose.object.timeout_s if rule == "decompose_object" else 0
            assert req.runtime_min == max(settings.resources.min_runtime_min,
                                          math.ceil((margin * s + limit) / 60)), rule
            assert req.threads == (settings.resources.threads if rule in THREADED else 1), rule
    wide = settings.updated({"resources": {"margin": 3.0}})
    assert job_resources(wide, "report", 100_000).mem_mb == math.ceil(3.0 * measured(settings, "report", 100_000)[0])


def test_coacd_jobs_ask_for_its_time_limit_once_a_run(settings):
    """CoACD is stopped at decompose.object.timeout_s: the job asks for that limit
    once for each run it may make (the default: at 0.05, then 0.03 and 0.02 while its
    hulls are off the mesh by more than 3 mm), beyond its measured time times the
    margin."""
    c, margin = settings.resources.decompose_object, settings.resources.margin
    req = job_resources(settings, "decompose_object")
    assert req.runtime_min == math.ceil((margin * c.s + 3 * settings.decompose.object.timeout_s) / 60)
    longer = settings.updated({"decompose": {"object": {"timeout_s": 3600}}})
    assert job_resources(longer, "decompose_object").runtime_min == math.ceil((margin * c.s + 3 * 3600) / 60)
    once = settings.updated({"decompose": {"object": {"accuracy": {"max_error_m": None}}}})
    assert job_resources(once, "decompose_object").runtime_min == math.ceil((margin * c.s + 600) / 60)
    finer = settings.updated({"decompose": {"object": {"threshold": 0.025}}})  # only 0.02 is finer
    assert job_resources(finer, "decompose_object").runtime_min == math.ceil((margin * c.s + 2 * 600) / 60)


def test_training_scales_with_samples_points_and_epochs_and_asks_for_gpus(settings):
    c = settings.resources.train_model
    cores = settings.resources.threads
    full = settings.updated({"dataset": "data.tsv"})  # not the demo: train.epochs (100)
    _, s = measured(full, "train_model", 1000)
    assert s == pytest.approx(c.s + c.cpu_s_per_kpoint_epoch * 1000 * 2.048 * 100 / cores)
    fewer = full.updated({"train": {"epochs": 10}, "points": {"n_points": 1024}})
    _, s_small = measured(fewer, "train_model", 1000)
    assert s_small - c.s == pytest.approx((s - c.s) / 20)
    # memory follows a batch's points: more samples than a batch add nothing
    assert measured(full, "train_model", 64)[0] == measured(full, "train_model", 10_000)[0]
    assert measured(full, "train_model", 64)[0] > measured(full, "train_model", 8)[0]
    assert job_resources(full, "train_model").gpus == 0 and "gpu" not in job_resources(full, "train_model").resources()
    gpu = full.updated({"resources": {"train_gpus": 1}})
    assert job_resources(gpu, "train_model").resources()["gpu"] == 1
    assert job_resources(gpu, "evaluate_model").gpus == 0


def test_grasp_metrics_share_a_grasps_cpu_time_over_the_threads(settings):
    for rule in ("grasp_metrics", "optimise_metrics"):
        c, cores = getattr(settings.resources, rule), settings.resources.threads
        assert threads(settings, rule) == cores
        _, s = measured(settings, rule, 64)
        assert s == pytest.approx(c.s + 64 * c.cpu_s_per_sample / cores), rule
        _, s8 = measured(settings.updated({"resources": {"threads": 8}}), rule, 64)
        assert s8 - c.s == pytest.approx((s - c.s) * cores / 8), rule


def test_an_objects_optimisation_grows_with_both_methods_grasps_steps_and_sweep(settings):
    """optimise_object runs both methods on rotations x draws grasps: each batch's and
    each grasp's optimisation steps, each grasp's labelling sweep; memory with a
    batch's grasps."""
    c, cores, opt = settings.resources.optimise_object, settings.resources.threads, settings.optimise
    n = opt.rotations * opt.draws
    assert n == opt.batch_size == 20  # one batch
    mem, s = measured(settings, "optimise_object", n)
    kiter = (opt.init_iterations + opt.iterations) / 1000  # 1.2
    steps = kiter * (c.cpu_s_per_batch_kiteration + n * c.cpu_s_per_grasp_kiteration)
    sweeps = n * c.cpu_s_per_kstep * 45.0
    assert s == pytest.approx(c.s + 2 * (steps + sweeps) / cores)
    assert mem == pytest.approx(c.mem_mb + c.mb_per_batch_grasp * n)
    # a tenth of the steps: the optimisation's share a tenth
    few = settings.updated({"optimise": {"init_iterations": 20, "iterations": 100}})
    _, s_few = measured(few, "optimise_object", n)
    assert s_few == pytest.approx(c.s + 2 * (steps / 10 + sweeps) / cores)
    # a penetration sweep of two weights: both methods three times
    swept = settings.updated({"optimise": {"w_pene_sweep": [1.0, 3.0]}})
    _, s_swept = measured(swept, "optimise_object", n)
    assert s_swept == pytest.approx(c.s + 6 * (steps + sweeps) / cores)
    # two batches: twice the time, memory as one batch's
    mem2, s2 = measured(settings, "optimise_object", 2 * n)
    assert (mem2, s2 - c.s) == (pytest.approx(mem), pytest.approx(2 * (s - c.s)))
    # 21 grasps: a second batch of one
    _, s21 = measured(settings, "optimise_object", n + 1)
    assert s21 - s == pytest.approx(2 * (kiter * (c.cpu_s_per_batch_kiteration + c.cpu_s_per_grasp_kiteration)
                                         + c.cpu_s_per_kstep * 45.0) / cores)


def test_every_rule_has_its_figures_in_the_config(settings):
    assert set(RULES) == set(SCOPE)
    assert set(LOCAL) <= set(RULES)
    figures = {k for k, v in settings.resources.as_dict().items() if isinstance(v, dict)}
    assert figures == set(RULES)
    with pytest.raises(KeyError, match="no resources for rule 'nope'"):
        job_resources(settings, "nope")


# ------------------------------------------------------------ what the rules ask


def dry_run(tmp_path: Path, *args: str, configfiles: tuple[Path, ...] = ()) -> str:
    """A dry-run of the workflow (its own results and working directory), every job
    printed; stdout and stderr together."""
    wd = tmp_path / "wd"
    wd.mkdir(exist_ok=True)
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(wd), "-n", "--cores", "64",
           *args, "--configfile", *map(str, configfiles)]
    proc = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-4000:]
    return proc.stdout


def job_requests(output: str) -> list[tuple[str, str, dict[str, str]]]:
    """(rule, wildcards, resources and threads) of every job a Snakemake output lists:
    its message line (common.smk job_message), or the rule block of one without."""
    from projects import job_messages

    jobs = job_messages(output)
    blocks = re.finditer(r"^(?:local)?(?:rule|checkpoint) (\w+):\n((?:    .*\n?)*)", output, re.M)
    for m in blocks:
        body = m[2]
        wildcards = re.search(r"^    wildcards: (.*)$", body, re.M)
        res = re.search(r"^    resources: (.*)$", body, re.M)
        asked = dict(item.split("=", 1) for item in res[1].split(", ")) if res else {}
        t = re.search(r"^    threads: (\d+)$", body, re.M)
        asked["threads"] = t[1] if t else "1"
        jobs.append((m[1], wildcards[1] if wildcards else "", asked))
    return jobs


def lacking(output: str) -> list[str]:
    """The jobs of a dry-run that ask for no memory or no time."""
    return [f"{rule} {w}".strip() for rule, w, asked in job_requests(output)
            if rule not in TARGETS and not {"mem_mb", "runtime"} <= set(asked)]


def test_the_check_finds_a_rule_without_resources(tmp_path):
    """The check itself: a workflow with a rule that names no resources fails it."""
    snakefile = tmp_path / "Snakefile"
    snakefile.write_text(
        'rule all:\n    input: "a", "b"\n\n'
        'rule bare:\n    output: "a"\n    shell: "touch {output}"\n\n'
        'rule asks:\n    output: "b"\n    threads: 2\n    resources:\n        mem_mb=100,\n        runtime=5,\n'
        '    shell: "touch {output}"\n'
    )
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(snakefile), "-d", str(tmp_path), "-n",
                           "--cores", "64"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout
    assert lacking(proc.stdout) == ["bare"]
    assert {r: a["threads"] for r, _, a in job_requests(proc.stdout)} == {"bare": "1", "asks": "2", "all": "1"}


#: the optimisation the dry-run plans: both objects of CI's dataset, 6 grasps each
OPTIMISE = {"objects": ["can", "box"], "rotations": 2, "draws": 3}


def two_meshes_config(tmp_path: Path, **over) -> Path:
    config = yaml.safe_load((TWO_MESHES / "config.yaml").read_text())
    config["dataset"] = str(TWO_MESHES / "data" / "manifest.tsv")
    config["results"] = str(tmp_path / "results")
    config.setdefault("decompose", {}).setdefault("object", {})["cache"] = str(tmp_path / "cache")
    config.update(over)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


@pytest.mark.slow
def test_every_rule_asks_for_what_the_model_says(tmp_path, grab_fixture, fake_mano):
    """Both execution modes, the training and the optimisation, on CI's dataset, and
    the demo's first rules: every job of every rule that runs a command asks for memory, time and
    threads, the figures of forcelabel.resources for that job's samples."""
    seen: dict[str, int] = {}
    defined: set[str] = set()
    optimise = tmp_path / "optimise.yaml"
    optimise.write_text(yaml.safe_dump({"optimise": OPTIMISE}))
    for mode in ("sample", "shard"):
        folder = tmp_path / mode
        folder.mkdir()
        configfile = two_meshes_config(folder, execution={"jobs": mode})
        settings = load_settings(configfile)
        out = dry_run(folder, "all", "train", configfiles=(configfile,))
        assert lacking(out) == []
        per_shard = settings.shard.samples_per_shard
        n = 6  # the dataset's samples: two shards, of 4 and 2
        if mode == "shard":
            # the optimisation of two named objects (optimise.objects: no training to
            # wait for, so a dry-run lists its jobs), 2 rotations x 3 draws each
            out += dry_run(folder, "optimise", configfiles=(configfile, optimise))
            settings = settings.updated({"optimise": OPTIMISE})
        for rule, wildcards, asked in job_requests(out):
            if rule in TARGETS:
                continue
            samples = {"shard": per_shard if wildcards == "shard=00000" else n - per_shard,
                       "dataset": n, "object": 2 * 3, "generated": 2 * 2 * 3}.get(SCOPE[rule], 1)
            req = job_resources(settings, rule, samples)
            assert int(asked["mem_mb"]) == req.mem_mb, (rule, wildcards, asked)
            assert int(asked["runtime"]) == req.runtime_min, (rule, wildcards, asked)
            assert int(asked["threads"]) == req.threads, (rule, wildcards, asked)
            assert int(asked.get("gpu", 0)) == req.gpus, (rule, asked)
            seen[rule] = seen.get(rule, 0) + 1
        listed = subprocess.run(
            [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(folder / "wd"),
             "--list-rules", "--configfile", str(configfile)],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600)
        assert listed.returncode == 0, listed.stdout
        defined |= {line.strip() for line in listed.stdout.splitlines() if re.fullmatch(r"\s*\w+", line)}
    # the demo: its dataset rule and the checkpoint, before the demo exists
    demo = tmp_path / "demo"
    demo.mkdir()
    override = demo / "here.yaml"
    # many grasps, so that the demo's request is above the least a job asks for
    override.write_text(f"results: {demo / 'results'}\ndemo: {{n_grasps: 2000}}\n")
    out = dry_run(demo, configfiles=(override,))
    assert lacking(out) == []
    settings = load_settings({"demo": {"n_grasps": 2000}})
    assert job_resources(settings, "demo", 2000).runtime_min > settings.resources.min_runtime_min
    for rule, _, asked in job_requests(out):
        if rule in ("demo", "prepare_manifest"):
            req = job_resources(settings, rule, settings.demo.n_grasps)
            assert (int(asked["mem_mb"]), int(asked["runtime"])) == (req.mem_mb, req.runtime_min), rule
            seen[rule] = seen.get(rule, 0) + 1
    # an imported dataset (a GRAB root): its import rule, before the import exists
    grab = tmp_path / "grab"
    grab.mkdir()
    override = grab / "here.yaml"
    override.write_text(yaml.safe_dump({"results": str(grab / "results"), "dataset": str(grab_fixture[0]),
                                        "hand": {"mano_path": str(fake_mano)}}))
    out = dry_run(grab, configfiles=(override,))
    assert lacking(out) == []
    for rule, _, asked in job_requests(out):
        if rule == "import_dataset":
            req = job_resources(default_settings(), rule, 1)
            assert (int(asked["mem_mb"]), int(asked["runtime"])) == (req.mem_mb, req.runtime_min), rule
            seen[rule] = seen.get(rule, 0) + 1
    # every rule of the workflow was seen, and the model knows every rule that runs
    assert set(seen) == set(RULES), sorted(set(RULES) - set(seen))
    assert defined - TARGETS == set(RULES), defined
