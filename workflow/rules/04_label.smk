# Stage 4: the label frame (least acceleration under d_th) and its contact labels,
# and the scene users open (the chosen damping ratio, a keyframe at the label frame).
# The per-sample label files are kept: they are what a shard is rebuilt from when
# one of its samples is retried.


rule label:
    input:
        manifest=prepared_manifest(),
        scene=sample_file("work_scene"),
        sweep=sample_file("sweep"),
        object=object_hulls,
    output:
        labels=sample_file("labels"),
        scene=keep(directory(sample_file("scene")), "keep_scenes"),
    params:
        config=json.dumps(label_settings(SETTINGS), sort_keys=True),
        row=sample_row,
    message:
        job_message("the label frame and contacts", wildcards=("sample",))
    threads: rule_threads("label")
    resources:
        mem_mb=mem_mb("label"),
        runtime=runtime_min("label"),
    log:
        f"{RESULTS}/logs/label/{{sample}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/label/{{sample}}.tsv"
    shell:
        "forcelabel label --manifest {input.manifest} --sample {wildcards.sample}"
        " --scene {input.scene} --sweep {input.sweep} --object-hulls {input.object} --out {output.labels} --viewer-scene {output.scene}"
        " --config-json {params.config:q} > {log} 2>&1"
