# Stage 2: one MJCF scene per sample, built with MjSpec, for the sweep (hand damping
# ratio 1). The label stage writes the scene users open, with the chosen r:
#   python -m mujoco.viewer --mjcf=results/scenes/<sample>/scene.xml


rule mjcf:
    input:
        manifest=prepared_manifest(),
        hand=f"{WORK}/hand_hulls/{{sample}}.npz",
        object=object_hulls,
    output:
        scene=keep(directory(f"{WORK}/scenes/{{sample}}"), "keep_intermediate"),
    params:
        config=stage_config("world", "scene", "decompose"),
        row=sample_row,
    message:
        job_message("the sweep's scene", wildcards=("sample",))
    threads: rule_threads("mjcf")
    resources:
        mem_mb=mem_mb("mjcf"),
        runtime=runtime_min("mjcf"),
    log:
        f"{RESULTS}/logs/mjcf/{{sample}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/mjcf/{{sample}}.tsv"
    shell:
        "forcelabel mjcf --manifest {input.manifest} --sample {wildcards.sample}"
        " --hand-hulls {input.hand} --object-hulls {input.object} --out {output.scene}"
        " --config-json {params.config:q} > {log} 2>&1"
