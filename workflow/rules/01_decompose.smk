# Stage 1: convex decomposition. CoACD runs once per distinct object (keyed by the
# mesh's content), in a child process with a time limit, through a hull cache that
# other datasets with the same objects reuse; the hand is split into its 16 parts.


rule decompose_object:
    input:
        mesh=object_mesh,
    output:
        hulls=f"{WORK}/object_hulls/{{key}}.npz",
    params:
        config=object_config(),
        cache=config["decompose"]["object"]["cache"],
    threads: rule_threads("decompose_object")
    resources:
        mem_mb=mem_mb("decompose_object"),
        runtime=runtime_min("decompose_object"),
        coacd_timeout_s=config["decompose"]["object"]["timeout_s"],
    log:
        f"{RESULTS}/logs/decompose_object/{{key}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/decompose_object/{{key}}.tsv"
    shell:
        "forcelabel decompose-object --mesh {input.mesh:q} --out {output.hulls}"
        " --cache {params.cache:q} --timeout-s {resources.coacd_timeout_s}"
        " --config-json {params.config:q} > {log} 2>&1"


rule decompose_hand:
    input:
        manifest=rules.prepare_manifest.output.manifest,
        hand=hand_files,
    output:
        hulls=keep(f"{WORK}/hand_hulls/{{sample}}.npz", "keep_intermediate"),
    params:
        config=stage_config("hand", "decompose"),
    threads: rule_threads("decompose_hand")
    resources:
        mem_mb=mem_mb("decompose_hand"),
        runtime=runtime_min("decompose_hand"),
    log:
        f"{RESULTS}/logs/decompose_hand/{{sample}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/decompose_hand/{{sample}}.tsv"
    shell:
        "forcelabel decompose-hand --manifest {input.manifest} --sample {wildcards.sample}"
        " --out {output.hulls} --config-json {params.config:q} > {log} 2>&1"
