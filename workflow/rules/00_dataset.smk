# Stage 0: the dataset. The demo is built when config dataset is "demo"; any
# manifest is then read, checked and its objects keyed by content.


rule demo:
    output:
        manifest=f"{RESULTS}/demo/manifest.tsv",
    params:
        config=stage_config("demo", "hand"),
        out=f"{RESULTS}/demo",
    log:
        f"{RESULTS}/logs/demo.log",
    shell:
        "forcelabel demo --out {params.out} --config-json {params.config:q} > {log} 2>&1"


checkpoint prepare_manifest:
    input:
        manifest=manifest_source(),
    output:
        manifest=f"{RESULTS}/manifest.parquet",
    params:
        objects=manifest_keys(),
    log:
        f"{RESULTS}/logs/prepare_manifest.log",
    shell:
        "forcelabel prepare --manifest {input.manifest} --out {output.manifest} > {log} 2>&1"
