# Stage 2: one MJCF scene per sample, built with MjSpec, for the sweep (hand damping
# ratio 1). The label stage writes the scene users open, with the chosen r:
#   python -m mujoco.viewer --mjcf=results/scenes/<sample>/scene.xml


rule scene:
    input:
        manifest=prepared_manifest(),
        hand=sample_file("hand_hulls"),
        object=object_hulls,
    output:
        scene=keep(directory(sample_file("work_scene")), "keep_intermediate"),
    params:
        config=stage_config("world", "scene", "decompose"),
        row=sample_row,
    message:
        job_message("the sweep's scene", wildcards=("sample",))
    threads: rule_threads("scene")
    resources:
        mem_mb=mem_mb("scene"),
        runtime=runtime_min("scene"),
    log:
        f"{RESULTS}/logs/scene/{{sample}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/scene/{{sample}}.tsv"
    shell:
        "forcelabel scene --manifest {input.manifest} --sample {wildcards.sample}"
        " --hand-hulls {input.hand} --object-hulls {input.object} --out {output.scene}"
        " --config-json {params.config:q} > {log} 2>&1"
