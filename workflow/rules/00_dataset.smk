# Stage 0: the dataset. The demo is built when config dataset is "demo"; any
# manifest is then read, checked and its objects keyed by content.


rule demo:
    output:
        manifest=f"{RESULTS}/demo/manifest.tsv",
    params:
        config=stage_config("demo", "hand"),
        out=f"{RESULTS}/demo",
    threads: rule_threads("demo")
    resources:
        mem_mb=mem_mb("demo"),
        runtime=runtime_min("demo"),
    log:
        f"{RESULTS}/logs/demo.log",
    benchmark:
        f"{RESULTS}/benchmarks/demo.tsv"
    shell:
        "forcelabel demo --out {params.out} --config-json {params.config:q} > {log} 2>&1"


checkpoint prepare_manifest:
    input:
        manifest=manifest_source(),
    output:
        manifest=f"{RESULTS}/manifest.parquet",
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
