# Stage 5: Parquet shards of samples_per_shard samples each, and the run summary.


if SETTINGS.execution.jobs == "sample":

    rule shard:
        input:
            manifest=prepared_manifest(),
            labels=shard_labels,
        output:
            samples=f"{RESULTS}/labels/samples/part-{{shard}}.parquet",
            contacts=f"{RESULTS}/labels/contacts/part-{{shard}}.parquet",
        params:
            config=stage_config("scene", "sweep", "label", "sanity"),
            rows=shard_rows,
        message:
            job_message("a label shard", wildcards=("shard",))
        threads: rule_threads("shard")
        resources:
            mem_mb=mem_mb("shard"),
            runtime=runtime_min("shard"),
        log:
            f"{RESULTS}/logs/shard/{{shard}}.log",
        benchmark:
            f"{RESULTS}/benchmarks/shard/{{shard}}.tsv"
        shell:
            "forcelabel shard --manifest {input.manifest} --labels {input.labels}"
            " --samples-out {output.samples} --contacts-out {output.contacts}"
            " --config-json {params.config:q} > {log} 2>&1"

else:

    # execution.jobs: shard (the default) -- one job per shard runs every per-sample
    # stage of its samples in one process (docs/scaling.md); the same files,
    # the same bytes
    rule label_shard:
        input:
            manifest=prepared_manifest(),
            objects=shard_object_hulls,
        output:
            samples=f"{RESULTS}/labels/samples/part-{{shard}}.parquet",
            contacts=f"{RESULTS}/labels/contacts/part-{{shard}}.parquet",
        params:
            config=json.dumps(
                operational_removed({**label_settings(SETTINGS), **SETTINGS.as_dict("shard", "sanity")}),
                sort_keys=True,
            ),
            rows=shard_rows,
            hands=shard_hand_state,
            results=folder("output", "samples", up=3),
        message:
            job_message("every stage of a shard's samples (log: {log})", wildcards=("shard",), gpu=True)
        threads: rule_threads("label_shard")
        resources:
            mem_mb=mem_mb("label_shard"),
            runtime=runtime_min("label_shard"),
            shard_max=shard_max(),
            idle_helper=idle_helper(),
            **sweep_backend_resources(),  # sweep.backend: warp searches the shard's samples at once on a GPU
        log:
            f"{RESULTS}/logs/label_shard/{{shard}}.log",
        benchmark:
            f"{RESULTS}/benchmarks/label_shard/{{shard}}.tsv"
        shell:
            "forcelabel label-shard --manifest {input.manifest} --shard {wildcards.shard}"
            " --results {params.results} --threads {threads} --max-shards {resources.shard_max}"
            " --idle-helper {resources.idle_helper}"
            " --samples-out {output.samples} --contacts-out {output.contacts}"
            " --config-json {params.config:q}"
            + sweep_backend_options()
            + " 2>&1 | tee {log}"


rule summary:
    input:
        samples=all_shard_files("samples"),
        contacts=all_shard_files("contacts"),
    output:
        summary=f"{RESULTS}/summary.md",
    params:
        results=folder("output", "summary"),
        report=f"{REPORT}/index.html",
    message:
        job_message("the run summary, {output.summary}")
    threads: rule_threads("summary")
    resources:
        mem_mb=mem_mb("summary"),
        runtime=runtime_min("summary"),
    log:
        f"{RESULTS}/logs/summary.log",
    benchmark:
        f"{RESULTS}/benchmarks/summary.tsv"
    shell:
        "forcelabel summary --samples {input.samples} --contacts {input.contacts}"
        " --results {params.results:q} --report {params.report:q} --out {output.summary} > {log} 2>&1"
