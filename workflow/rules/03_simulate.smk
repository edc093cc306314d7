# Stage 3: the coarse then fine damping-ratio sweep; the candidates of a stage run
# in parallel on the rule's threads (mujoco.batch).


rule simulate:
    input:
        scene=f"{WORK}/scenes/{{sample}}",
    output:
        sweep=keep(f"{WORK}/sweep/{{sample}}.npz", "keep_intermediate"),
    params:
        config=stage_config("scene", "sweep"),
    message:
        job_message("the damping-ratio sweep", wildcards=("sample",))
    threads: rule_threads("simulate")
    resources:
        mem_mb=mem_mb("simulate"),
        runtime=runtime_min("simulate"),
    log:
        f"{RESULTS}/logs/simulate/{{sample}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/simulate/{{sample}}.tsv"
    shell:
        "forcelabel simulate --scene {input.scene} --out {output.sweep} --threads {threads}"
        " --config-json {params.config:q} > {log} 2>&1"
