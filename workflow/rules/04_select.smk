# Stage 4: the label frame (least acceleration under d_th) and its contact labels,
# and the scene users open (the chosen damping ratio, a keyframe at the label frame).
# The per-sample label files are kept: they are what a shard is rebuilt from when
# one of its samples is retried.


rule select:
    input:
        manifest=prepared_manifest(),
        scene=f"{WORK}/scenes/{{sample}}",
        sweep=f"{WORK}/sweep/{{sample}}.npz",
    output:
        labels=f"{WORK}/labels/{{sample}}.npz",
        scene=keep(directory(f"{RESULTS}/scenes/{{sample}}"), "keep_scenes"),
    params:
        config=json.dumps(label_settings(config), sort_keys=True),
        row=sample_row,
    message:
        job_message("the label frame and contacts", wildcards=("sample",))
    threads: rule_threads("select")
    resources:
        mem_mb=mem_mb("select"),
        runtime=runtime_min("select"),
    log:
        f"{RESULTS}/logs/select/{{sample}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/select/{{sample}}.tsv"
    shell:
        "forcelabel select --manifest {input.manifest} --sample {wildcards.sample}"
        " --scene {input.scene} --sweep {input.sweep} --out {output.labels} --viewer-scene {output.scene}"
        " --config-json {params.config:q} > {log} 2>&1"
