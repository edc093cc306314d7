# Stage 7: per-point training maps (docs/method.md 7), a points shard per label shard:
# n object points with normals, contact C_i, part h_i, force F_i and its class, of
# every labelled sample (results/labels/points/, schema in forcelabel.learning.points).


rule points:
    input:
        manifest=prepared_manifest(),
        samples=f"{RESULTS}/labels/samples/part-{{shard}}.parquet",
        contacts=f"{RESULTS}/labels/contacts/part-{{shard}}.parquet",
    output:
        points=f"{RESULTS}/labels/points/part-{{shard}}.parquet",
    params:
        config=stage_config("points", "world", "hand"),
    message:
        job_message("per-point training maps", wildcards=("shard",))
    threads: rule_threads("points")
    resources:
        mem_mb=mem_mb("points"),
        runtime=runtime_min("points"),
    log:
        f"{RESULTS}/logs/points/{{shard}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/points/{{shard}}.tsv"
    shell:
        "forcelabel points --manifest {input.manifest} --samples {input.samples}"
        " --contacts {input.contacts} --out {output.points}"
        " --config-json {params.config:q} > {log} 2>&1"


rule all_points:
    # a target, not a job: every labelled sample's maps without training, what the
    # oracle benchmark reads (bench/oracle.py, .test/oracle/)
    input:
        points_shards,
