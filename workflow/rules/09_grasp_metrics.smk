# Stage 9: the field's grasp metrics (SD by PyBullet, PD, IV, CR, diversity) of the
# dataset's own grasps, a shard at a time, on the labelling's object hulls; beside SD
# the labelling's own displacement. results/metrics/dataset/: grasps/part-*.parquet (a
# row per grasp) and summary.json (the set's means, shares, diversity), in the report.


rule grasp_metrics:
    input:
        manifest=prepared_manifest(),  # ancient: a changed row rescores through its samples shard
        objects=shard_object_hulls,
        # no hand files: a changed hand reruns label_shard, which rewrites this samples shard
        samples=f"{RESULTS}/labels/samples/part-{{shard}}.parquet",
    output:
        metrics=f"{METRICS}/dataset/grasps/part-{{shard}}.parquet",
    params:
        config=metrics_config(),
        hulls=OBJECT_HULLS_DIR,
    message:
        job_message("grasp metrics of a shard", wildcards=("shard",))
    threads: rule_threads("grasp_metrics")
    resources:
        mem_mb=mem_mb("grasp_metrics"),
        runtime=runtime_min("grasp_metrics"),
        shard_max=shard_max(),
    log:
        f"{RESULTS}/logs/grasp_metrics/{{shard}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/grasp_metrics/{{shard}}.tsv"
    shell:
        "forcelabel grasp-metrics --manifest {input.manifest} --shard {wildcards.shard}"
        " --hulls {params.hulls} --samples {input.samples} --out {output.metrics}"
        " --threads {threads} --max-shards {resources.shard_max} --config-json {params.config:q} > {log} 2>&1"


rule grasp_metrics_summary:
    input:
        parts=dataset_metrics_parts,
    output:
        summary=f"{METRICS}/dataset/summary.json",
    params:
        config=metrics_config(),
    message:
        job_message("grasp metrics summary, {output.summary}")
    threads: rule_threads("grasp_metrics_summary")
    resources:
        mem_mb=mem_mb("grasp_metrics_summary"),
        runtime=runtime_min("grasp_metrics_summary"),
    log:
        f"{RESULTS}/logs/grasp_metrics_summary.log",
    benchmark:
        f"{RESULTS}/benchmarks/grasp_metrics_summary.tsv"
    shell:
        "forcelabel grasp-metrics-summary --metrics {input.parts} --out {output.summary}"
        " --config-json {params.config:q} > {log} 2>&1"
