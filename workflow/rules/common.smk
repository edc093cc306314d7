# Shared settings and input functions of the forcelabel workflow.

import json
import sys
from pathlib import Path

from snakemake.exceptions import IncompleteCheckpointException, WorkflowError

from forcelabel.labelling import paths
from forcelabel.labelling.coacd_run import OPERATIONAL_KEYS
from forcelabel.labelling.settings import label_settings, operational_removed
from forcelabel.datasets.manifest import ManifestError
from forcelabel.datasets.prepare import content_key, prepare, read_prepared
from forcelabel.datasets.kind import dataset_kind
from forcelabel.files import files_state
from forcelabel import resources as job_requests
from forcelabel.generation import METHODS as OPTIMISE_METHODS
from forcelabel.generation import sweep_folder

RESULTS = SETTINGS.results
WORK = f"{RESULTS}/{paths.WORK}"
# the CoACD hull cache: decompose.object.cache, or under the results folder
COACD_CACHE = SETTINGS.decompose.object.cache or f"{RESULTS}/cache/coacd"
try:  # demo, manifest, or a GRAB or HO-3D root (imported by rule import_dataset)
    DATASET_KIND = dataset_kind(SETTINGS.dataset)
except ValueError as err:
    raise WorkflowError(str(err)) from None
IMPORTED = f"{RESULTS}/import/manifest.parquet"


def folder(of, name, up=1):
    """A param: the folder ``up`` levels above the rule's ``of`` ("input" or "output")
    file ``name``, so that no param hard-codes a path prefix of its files."""

    def param(wildcards, input, output):
        files = input if of == "input" else output
        return str(Path(files[name]).parents[up - 1])

    return param


def job_message(what, wildcards=(), gpu=False):
    """A job's message, one line that Snakemake prints instead of the rule's input and
    output lists (thousands of characters for a shard): the rule, its wildcards, what
    it makes and what it asks for, as ``label_shard shard=00001: every stage ...
    [threads=2, mem_mb=900, runtime=12]``."""
    where = ", ".join(f"{w}={{wildcards.{w}}}" for w in wildcards)
    asks = "threads={threads}, mem_mb={resources.mem_mb}, runtime={resources.runtime}"
    if gpu:
        asks += ", gpu={resources.gpu}"
    return "{rule}" + (f" {where}" if where else "") + f": {what} [{asks}]"


def stage_config(*sections):
    """The config sections a stage reads, as JSON: its params, so that changing a
    section reruns exactly the stages that read it."""
    return SETTINGS.as_json(*sections)


def sweep_backend_resources():
    """The sweep's backend settings (``sweep.backend``, ``sweep.warp``) as Snakemake
    resources (not params: a label is the CPU's for its r on either backend, so a
    change relabels nothing), passed on by the sweep's and label_shard's commands as
    their --backend and --warp-* options (:func:`sweep_backend_options`); the warp
    backend's jobs also ask for ``resources.sweep_gpus`` GPUs."""
    warp = SETTINGS.sweep.warp
    return {
        "gpu": SETTINGS.resources.sweep_gpus if SETTINGS.sweep.backend == "warp" else 0,
        "sweep_backend": SETTINGS.sweep.backend,
        "warp_device": warp.device or "auto",
        "warp_tile_samples": warp.tile_samples,
        "warp_tile_gap_m": str(warp.tile_gap_m),  # a float: as a string
        "warp_contacts_per_sample": warp.contacts_per_sample,
        "warp_max_geom_pairs": warp.max_geom_pairs,
        "warp_cpu_candidates": warp.cpu_candidates,
    }


def sweep_backend_options():
    """The --backend and --warp-* options of the sweep's and label_shard's commands, each
    from its resource of :func:`sweep_backend_resources` (``--warp-tile-samples
    {resources.warp_tile_samples}``, ...): one list for both rules."""
    warp = [name for name in sweep_backend_resources() if name.startswith("warp_")]
    return " --backend {resources.sweep_backend}" + "".join(
        f" --{name.replace('_', '-')} {{resources.{name}}}" for name in warp
    )


def sweep_config():
    """The sweep's params: the scene and sweep sections less the backend's settings
    (they come as resources, sweep_backend_resources)."""
    sections = label_settings(SETTINGS)
    return json.dumps({key: sections[key] for key in ("scene", "sweep")}, sort_keys=True)


def object_config():
    """CoACD's settings that change its hulls (not its time limits, size limit or cache
    folder: they decide whether it may run, not what it makes)."""
    obj = {k: v for k, v in SETTINGS.decompose.object.as_dict().items() if k not in OPERATIONAL_KEYS}
    return json.dumps({"decompose": {"object": obj}}, sort_keys=True)


def coacd_limit_ms(key):
    """decompose.object.<key> (s, or null: 0) in integer milliseconds, a Snakemake
    resource (not a param: a longer limit does not redo objects that succeeded;
    resources are integers, so seconds would lose their fractions)."""
    value = getattr(SETTINGS.decompose.object, key)
    return 0 if value is None else max(1, int(round(float(value) * 1000)))


def manifest_source():
    """The user's manifest, or the demo's (built by rule demo)."""
    if SETTINGS.dataset == "demo":
        return f"{RESULTS}/demo/manifest.tsv"
    if DATASET_KIND in ("grab", "ho3d", "dexycb", "oakink", "arctic"):
        return IMPORTED
    return SETTINGS.dataset


def _read_user_manifest():
    """A user's manifest, read (table only) when the workflow is parsed; a broken
    table stops the run before any job, with every problem listed."""
    if DATASET_KIND != "manifest":
        return None
    try:
        prep = prepare(SETTINGS.dataset)
    except ManifestError as err:
        raise WorkflowError(f"dataset {SETTINGS.dataset}: {err}") from None
    if prep.problems:
        ids = list(prep.problems)
        shown = ", ".join(ids[:10]) + (f", ... ({len(ids)} in all)" if len(ids) > 10 else "")
        print(
            f"forcelabel: {len(ids)} manifest row(s) cannot be labelled and will be failed rows "
            f"(stage manifest; `forcelabel validate {SETTINGS.dataset}` says why): {shown}",
            file=sys.stderr,
        )
    return prep


USER_MANIFEST = _read_user_manifest()


def prepared():
    """The prepared manifest. A user's manifest is read when the workflow is parsed
    (so that a dry-run shows every job); the demo's exists only after rule demo, so
    its jobs wait for checkpoint prepare_manifest (so do an imported dataset's)."""
    if DATASET_KIND != "manifest":
        return read_prepared(checkpoints.prepare_manifest.get().output.manifest)
    return USER_MANIFEST


def prepared_manifest():
    """The prepared manifest as an input of the per-sample and shard jobs: ``ancient``,
    so that they wait for it but do not all rerun when it is rewritten (it is, when
    the manifest or an object mesh changes); a changed row reruns its own jobs by
    their params (:func:`sample_row`, :func:`shard_rows`) and inputs."""
    return ancient(f"{RESULTS}/manifest.parquet")


def manifest_keys():
    """The prepare rule's param: a hash of the object meshes' content keys, so that a
    mesh changed (or repaired) in place rewrites the prepared manifest. The demo's
    objects are unknown when the workflow is parsed: rule demo's output reruns it."""
    return USER_MANIFEST.keys_digest() if USER_MANIFEST is not None else ""


def sample_row(wildcards):
    """The sample's row key (every field of its row, its object key, its problem)."""
    return prepared().row_key(wildcards.sample)


def shard_rows(wildcards):
    """The row keys of the shard's samples, hashed."""
    return prepared().rows_key(shard_ids(wildcards))


#: optimise.meshes, objects given by path: mesh -> content key (decomposed like the dataset's)
OPTIMISE_MESHES = {str(Path(m)): content_key(Path(m)) for m in SETTINGS.optimise.meshes}


def object_mesh_path(wildcards):
    """The mesh of object key ``wildcards.key``: the dataset's, or one of optimise.meshes."""
    meshes = prepared().mesh_of_key()
    if wildcards.key in meshes:
        return str(meshes[wildcards.key])
    return {key: path for path, key in OPTIMISE_MESHES.items()}[wildcards.key]


def object_mesh(wildcards):
    """The object's mesh, if it exists: a missing one is recorded as its samples'
    failure (stage decompose_object), not the run's."""
    mesh = object_mesh_path(wildcards)
    return [mesh] if Path(mesh).is_file() else []


def hand_files(wildcards):
    """The sample's hand mesh and labels, those that exist: a changed file reruns the
    sample; a missing one is recorded as the sample's failure, not the run's."""
    return [f for f in prepared().hand_files(wildcards.sample, SETTINGS.hand.mano_path) if Path(f).exists()]


def sample_file(name, sample="{sample}", key="{key}"):
    """The per-sample file ``name`` (forcelabel.labelling.paths.SAMPLE_FILES) under the
    results folder, for ``sample`` and object ``key`` (default: the rule's wildcards)."""
    return f"{RESULTS}/{paths.SAMPLE_FILES[name].format(sample=sample, key=key)}"


#: the object hull files' folder (grasp metrics look an object's hulls up by its key there)
OBJECT_HULLS_DIR = str(Path(sample_file("object_hulls")).parent)


def object_hulls(wildcards):
    return sample_file("object_hulls", key=prepared().key(wildcards.sample))


def shard_labels(wildcards):
    return [sample_file("labels", sample=s) for s in shard_ids(wildcards)]


def dataset_shards():
    """The sample ids of each shard (shard.samples_per_shard, shard.max_shards)."""
    return prepared().shards(SETTINGS.shard.samples_per_shard, SETTINGS.shard.max_shards)


def shard_ids(wildcards):
    return dataset_shards()[int(wildcards.shard)]


def shard_object_hulls(wildcards):
    p = prepared()
    return sorted({sample_file("object_hulls", key=p.key(s)) for s in shard_ids(wildcards)})


def idle_helper():
    """execution.idle_helper as a resource (1 or 0), passed on as --idle-helper: how a
    shard job runs, not what it makes, so not a param (a change reruns nothing)."""
    return int(bool(SETTINGS.execution.idle_helper))


def shard_max():
    """shard.max_shards as a resource (0: no limit), passed on as --max-shards: not a
    param (forcelabel.labelling.settings.OPERATIONAL), since a dataset's shards and so
    its jobs' row keys (:func:`shard_rows`) change only where it binds."""
    return SETTINGS.shard.max_shards or 0


def shard_hand_state(wildcards):
    """A param, not inputs: the state (size, time) of the shard's samples' hand files,
    hashed, so that a changed, added or removed file reruns the shard while the DAG
    holds no file per sample (10^6 of them at GRAB's scale)."""
    p = prepared()
    files = {f for s in shard_ids(wildcards) for f in p.hand_files(s, SETTINGS.hand.mano_path)}
    return files_state(sorted(files))


def shard_parts(folder):
    """Every shard's file under ``folder``, in shard order: ``part-NNNNN.parquet``."""
    return [f"{folder}/part-{k:05d}.parquet" for k in range(len(dataset_shards()))]


def all_shards(wildcards):
    return {table: shard_parts(f"{RESULTS}/labels/{table}") for table in ("samples", "contacts")}


def all_shard_files(table):
    """Every shard of ``table`` ("samples" or "contacts"), as an input function (a
    named input each, not unpack(): a dry-run before the demo exists then lists
    these jobs instead of failing to format their commands)."""
    return lambda wildcards: all_shards(wildcards)[table]


def keep(path, flag):
    """``path`` as a temp() output unless config shard.<flag> keeps it."""
    return path if getattr(SETTINGS.shard, flag) else temp(path)


# ---------------------------------------------------------------- job resources
# Each job asks for its threads, memory (mem_mb, MB) and time (runtime, minutes) --
# config resources: (the rules' measured benchmarks) scaled by the job's work, in
# forcelabel.resources; a scheduler (docs/scaling.md) reserves exactly that.


def n_samples():
    """The dataset's samples: the demo's grasps, or the manifest's rows (known when the
    workflow is parsed, before the demo exists), or an imported dataset's."""
    if SETTINGS.dataset == "demo":
        return int(SETTINGS.demo.n_grasps)
    if USER_MANIFEST is None:  # an imported dataset: its rows once imported, else unknown
        # (only the local prepare_manifest is planned before the import has run)
        if Path(IMPORTED).is_file():
            import pyarrow.parquet as pq

            return pq.ParquetFile(IMPORTED).metadata.num_rows
        return 1
    return len(USER_MANIFEST)


def _job_request(rule, wildcards):
    """``rule``'s request for the job of ``wildcards``: what its work is counted in
    (forcelabel.resources.SCOPE) decides the samples it is scaled by."""
    scope = job_requests.SCOPE[rule]
    if scope == "shard":
        samples = len(shard_ids(wildcards))
    elif scope == "dataset":
        samples = n_samples()
    elif scope == "demo":
        samples = int(SETTINGS.demo.n_grasps)
    elif scope in ("object", "generated"):
        # an object's grasps by one method; "generated": every test object's (known
        # when the job is made: after the training, or from optimise.objects)
        samples = int(SETTINGS.optimise.rotations) * int(SETTINGS.optimise.draws)
        if scope == "generated":
            samples *= n_optimise_objects()
    else:
        samples = 1
    return job_requests.job_resources(SETTINGS, rule, samples)


def rule_threads(rule):
    return job_requests.threads(SETTINGS, rule)


def mem_mb(rule):
    """The job's memory request, MB (a function of its wildcards)."""
    return lambda wildcards: _job_request(rule, wildcards).mem_mb


def runtime_min(rule):
    """The job's time request, minutes (a function of its wildcards)."""
    return lambda wildcards: _job_request(rule, wildcards).runtime_min


# ---------------------------------------------------------------- for 06_report.smk


REPORT = f"{RESULTS}/report"
REPORT_CATEGORY = "Label report"


def report_scenes(wildcards):
    """Every sample's scene folder: the gallery draws some of them, and naming them
    all keeps temp() scenes (shard.keep_scenes: false) until the report is drawn."""
    if SETTINGS.execution.jobs != "sample":
        return []  # a shard job writes its scenes itself
    return [sample_file("scene", sample=s) for ids in dataset_shards() for s in ids]


def report_config():
    """The config sections the report reads, as JSON (its params: a change redraws it)."""
    sections = ("world", "scene", "decompose", "label", "report")
    return SETTINGS.as_json(*sections)


# ---------------------------------------------------------------- for 07_points.smk


def points_shards(wildcards=None):
    """Every points shard of the dataset, in shard order."""
    return shard_parts(f"{RESULTS}/labels/points")


# ---------------------------------------------------------------- for 08_train.smk


MODEL = f"{RESULTS}/model"


def train_config():
    """The config the training reads, as JSON (its params: a change retrains)."""
    return json.dumps(
        {
            "train": SETTINGS.train.as_dict(),
            "points": SETTINGS.points.as_dict(),
            "world": SETTINGS.world.as_dict(),
            "decompose": {"object_mass_kg": SETTINGS.decompose.object_mass_kg},
        },
        sort_keys=True,
    )


# ---------------------------------------------------------------- for 09_grasp_metrics.smk


METRICS = f"{RESULTS}/metrics"


def metrics_config():
    """The settings the metrics read, as JSON (their params: a change rescores)."""
    return json.dumps(
        {
            "metrics": SETTINGS.metrics.as_dict(),
            "hand": SETTINGS.hand.as_dict(),
            "shard": {"samples_per_shard": SETTINGS.shard.samples_per_shard},
            "decompose": {
                "hand": SETTINGS.decompose.hand.as_dict(),
                "object": {"max_ch_vertex": SETTINGS.decompose.object.max_ch_vertex},
            },
        },
        sort_keys=True,
    )


def dataset_metrics_parts(wildcards=None):
    return shard_parts(f"{METRICS}/dataset/grasps")


# ---------------------------------------------------------------- for 10_optimise.smk


OPTIMISE = f"{RESULTS}/optimise"
#: The penetration sweep's folders under OPTIMISE (optimise.w_pene_sweep), and every
#: folder of one method's generated grasps: the methods', then each swept weight's.
OPTIMISE_SWEEP = [sweep_folder(w) for w in SETTINGS.optimise.w_pene_sweep]
OPTIMISE_METHOD_FOLDERS = [*OPTIMISE_METHODS, *(f"{f}/{m}" for f in OPTIMISE_SWEEP for m in OPTIMISE_METHODS)]
#: The report's name of each method.
OPTIMISE_NAMES = {"force_aware": "force-aware", "baseline": "baseline"}




def optimise_config():
    """The settings the optimisation and its labelling read, as JSON (a change reruns)."""
    sections = ("optimise", "hand", "world", "decompose", "scene", "sweep", "label", "sanity", "shard", "points")
    return SETTINGS.as_json(*sections)


def optimise_objects():
    """object id -> (mesh, content key) of every test object. The held-out objects are
    the trained model's own split (config.json), so this waits for the training."""
    by_id = prepared().objects()
    ids = SETTINGS.optimise.objects
    if ids is None:
        split = json.loads(Path(checkpoints.train_model.get().output.config).read_text())["split"]
        ids = split["test_objects"]
    unknown = sorted(set(ids) - set(by_id))
    if unknown:
        raise WorkflowError(f"optimise.objects: not in the dataset: {', '.join(unknown)}")
    out = {i: by_id[i] for i in ids}
    for path, key in OPTIMISE_MESHES.items():
        out[Path(path).stem] = (path, key)
    return out


def n_optimise_objects():
    """The test objects' count, for a job request: before checkpoint train_model (or
    the demo's prepare_manifest) has run, those known without it (optimise.objects,
    optimise.meshes). A resource function must not raise the checkpoint's exception
    (Snakemake 9 turns it into an int that its resource code then fails on, "'int'
    object has no attribute 'constrain'"); the job is made again, with its real
    request, once the checkpoint has run."""
    try:
        return len(optimise_objects())
    except IncompleteCheckpointException:
        return len(SETTINGS.optimise.objects or ()) + len(OPTIMISE_MESHES)


def optimise_mesh(wildcards):
    return optimise_objects()[wildcards.object][0]


def optimise_hulls(wildcards):
    return sample_file("object_hulls", key=optimise_objects()[wildcards.object][1])


def penetration_sweep_args():
    """The optimisation report's ``--penetration-sweep`` (empty without a sweep): each
    method's summary at optimise.w_pene and at each swept weight."""
    if not OPTIMISE_SWEEP:
        return ""
    weights = [SETTINGS.optimise.w_pene, *SETTINGS.optimise.w_pene_sweep]
    folders = [OPTIMISE, *(f"{OPTIMISE}/{f}" for f in OPTIMISE_SWEEP)]
    items = [f"{OPTIMISE_NAMES[m]}@{float(w):g}={folder}/{m}/metrics/summary.json"
             for m in OPTIMISE_METHODS for w, folder in zip(weights, folders)]
    return " --penetration-sweep " + " ".join(f"'{i}'" for i in items)


def optimise_parts(method):
    def parts(wildcards):
        return [f"{OPTIMISE}/{method}/metrics/grasps/{o}.parquet" for o in optimise_objects()]

    return parts
