# Stage 3: the coarse then fine damping-ratio sweep; the candidates of a stage run
# in parallel on the rule's threads (mujoco.batch), or with sweep.backend: warp on MuJoCo Warp.


rule sweep:
    input:
        scene=sample_file("work_scene"),
    output:
        sweep=keep(sample_file("sweep"), "keep_intermediate"),
    params:
        config=sweep_config(),
    message:
        job_message("the damping-ratio sweep", wildcards=("sample",), gpu=True)
    threads: rule_threads("sweep")
    resources:
        mem_mb=mem_mb("sweep"),
        runtime=runtime_min("sweep"),
        **sweep_backend_resources(),
    log:
        f"{RESULTS}/logs/sweep/{{sample}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/sweep/{{sample}}.tsv"
    shell:
        "forcelabel sweep --scene {input.scene} --out {output.sweep} --threads {threads}"
        " --config-json {params.config:q}"
        + sweep_backend_options()
        + " > {log} 2>&1"
