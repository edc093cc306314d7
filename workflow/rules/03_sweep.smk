# Stage 3: the coarse then fine damping-ratio sweep; the candidates of a stage run
# in parallel on the rule's threads (mujoco.batch).


rule sweep:
    input:
        scene=sample_file("work_scene"),
    output:
        sweep=keep(sample_file("sweep"), "keep_intermediate"),
    params:
        config=stage_config("scene", "sweep"),
    message:
        job_message("the damping-ratio sweep", wildcards=("sample",))
    threads: rule_threads("sweep")
    resources:
        mem_mb=mem_mb("sweep"),
        runtime=runtime_min("sweep"),
    log:
        f"{RESULTS}/logs/sweep/{{sample}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/sweep/{{sample}}.tsv"
    shell:
        "forcelabel sweep --scene {input.scene} --out {output.sweep} --threads {threads}"
        " --config-json {params.config:q} > {log} 2>&1"
