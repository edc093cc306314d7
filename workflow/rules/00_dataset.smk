# Stage 0: the dataset. The demo is built when config dataset is "demo", a GRAB or
# HO-3D root is imported (MANO hands, docs/datasets.md); any manifest is then
# read, checked and its objects keyed by content.


import shlex


rule demo:
    output:
        manifest=f"{RESULTS}/demo/manifest.tsv",
    params:
        config=stage_config("demo", "hand"),
        out=folder("output", "manifest"),
    message:
        job_message("the demo dataset, {output.manifest}")
    threads: rule_threads("demo")
    resources:
        mem_mb=mem_mb("demo"),
        runtime=runtime_min("demo"),
    log:
        f"{RESULTS}/logs/demo.log",
    benchmark:
        f"{RESULTS}/benchmarks/demo.tsv"
    shell:
        "forcelabel demo --out {params.out} --threads {threads} --config-json {params.config:q} > {log} 2>&1"


if DATASET_KIND in ("grab", "ho3d", "dexycb", "oakink", "arctic"):
    if not SETTINGS.hand.mano_path:
        raise WorkflowError(
            f"dataset {SETTINGS.dataset} is a {DATASET_KIND} root: set hand.mano_path to your MANO "
            "folder (MANO_RIGHT.pkl, MANO_LEFT.pkl) in a --configfile"
        )
    if DATASET_KIND == "ho3d" and not SETTINGS.import_.ho3d.ycb_path:
        raise WorkflowError(f"dataset {SETTINGS.dataset} is an HO-3D root: set import.ho3d.ycb_path")

if DATASET_KIND == "demo" and SETTINGS.demo.objects is not None:
    from forcelabel.datasets.demo.dataset import demo_objects_chosen

    try:  # an id that is no demo object's stops here, before any job
        demo_objects_chosen(SETTINGS)
    except ConfigError as err:
        raise WorkflowError(f"invalid config: {err}") from None


rule import_dataset:
    output:
        manifest=IMPORTED,
    params:
        kind=DATASET_KIND,
        root=SETTINGS.dataset,
        mano=SETTINGS.hand.mano_path,
        ycb=(f" --ycb {shlex.quote(str(SETTINGS.import_.ho3d.ycb_path))}"
             if DATASET_KIND == "ho3d" else ""),
        config=stage_config("import"),
    message:
        job_message("import {params.kind}, {output.manifest}")
    threads: rule_threads("import_dataset")
    resources:
        mem_mb=mem_mb("import_dataset"),
        runtime=runtime_min("import_dataset"),
    log:
        f"{RESULTS}/logs/import.log",
    benchmark:
        f"{RESULTS}/benchmarks/import.tsv"
    shell:
        "forcelabel import {params.kind} --root {params.root:q} --mano {params.mano:q}{params.ycb}"
        " --out {output.manifest} --config-json {params.config:q} > {log} 2>&1"


checkpoint prepare_manifest:
    input:
        manifest=manifest_source(),
    output:
        manifest=f"{RESULTS}/manifest.parquet",
    params:
        objects=manifest_keys(),
    message:
        job_message("the prepared manifest, {output.manifest}")
    threads: rule_threads("prepare_manifest")
    resources:
        mem_mb=mem_mb("prepare_manifest"),
        runtime=runtime_min("prepare_manifest"),
    log:
        f"{RESULTS}/logs/prepare_manifest.log",
    benchmark:
        f"{RESULTS}/benchmarks/prepare_manifest.tsv"
    shell:
        "forcelabel prepare --manifest {input.manifest} --out {output.manifest} > {log} 2>&1"
