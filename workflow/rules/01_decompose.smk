# Stage 1: convex decomposition. CoACD runs once per distinct object (keyed by the
# mesh's content), in a child process with a time limit, through a hull cache that
# other datasets with the same objects reuse; the hand is split into its 16 parts.


rule decompose_object:
    input:
        mesh=object_mesh,  # none when missing: the failure is its samples'
    output:
        hulls=sample_file("object_hulls"),
    params:
        config=object_config(),
        cache=COACD_CACHE,
        mesh=object_mesh_path,
    message:
        job_message("CoACD hulls of an object", wildcards=("key",))
    threads: rule_threads("decompose_object")
    # the limits are resources, not params: a change redoes no object that succeeded
    resources:
        mem_mb=mem_mb("decompose_object"),
        runtime=runtime_min("decompose_object"),
        coacd_cpu_limit_ms=coacd_limit_ms("timeout_s"),
        coacd_wall_limit_ms=coacd_limit_ms("wall_timeout_s"),
        coacd_max_faces=SETTINGS.decompose.object.max_faces,
        coacd_min_thickness_m=str(SETTINGS.decompose.object.min_thickness_m),  # a float: as a string
    log:
        f"{RESULTS}/logs/decompose_object/{{key}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/decompose_object/{{key}}.tsv"
    shell:
        "forcelabel decompose-object --mesh {params.mesh:q} --out {output.hulls}"
        " --cache {params.cache:q} --cpu-limit-ms {resources.coacd_cpu_limit_ms}"
        " --wall-limit-ms {resources.coacd_wall_limit_ms} --max-faces {resources.coacd_max_faces}"
        " --min-thickness-m {resources.coacd_min_thickness_m}"
        " --config-json {params.config:q} > {log} 2>&1"


rule decompose_hand:
    input:
        manifest=prepared_manifest(),
        hand=hand_files,
    output:
        hulls=keep(sample_file("hand_hulls"), "keep_intermediate"),
    params:
        config=stage_config("hand", "decompose"),
        row=sample_row,
    message:
        job_message("the hand's part hulls", wildcards=("sample",))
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
