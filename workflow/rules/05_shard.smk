# Stage 5: Parquet shards of samples_per_shard samples each, and the run summary.


rule shard:
    input:
        manifest=rules.prepare_manifest.output.manifest,
        labels=shard_labels,
    output:
        samples=f"{RESULTS}/labels/samples/part-{{shard}}.parquet",
        contacts=f"{RESULTS}/labels/contacts/part-{{shard}}.parquet",
    params:
        config=stage_config("scene", "sweep", "label"),
    log:
        f"{RESULTS}/logs/shard/{{shard}}.log",
    shell:
        "forcelabel shard --manifest {input.manifest} --labels {input.labels}"
        " --samples-out {output.samples} --contacts-out {output.contacts}"
        " --config-json {params.config:q} > {log} 2>&1"


rule summary:
    input:
        unpack(all_shards),
    output:
        summary=f"{RESULTS}/summary.md",
    log:
        f"{RESULTS}/logs/summary.log",
    shell:
        "forcelabel summary --samples {input.samples} --contacts {input.contacts}"
        " --out {output.summary} > {log} 2>&1"
