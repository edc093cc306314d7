# Stage 4: the label frame (least acceleration under d_th) and its contact labels.
# The per-sample label files are kept: they are what a shard is rebuilt from when
# one of its samples is retried.


rule select:
    input:
        scene=f"{RESULTS}/scenes/{{sample}}",
        sweep=f"{WORK}/sweep/{{sample}}.npz",
    output:
        labels=f"{WORK}/labels/{{sample}}.npz",
    params:
        config=json.dumps(label_settings(config), sort_keys=True),
    log:
        f"{RESULTS}/logs/select/{{sample}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/select/{{sample}}.tsv"
    shell:
        "forcelabel select --scene {input.scene} --sweep {input.sweep} --out {output.labels}"
        " --config-json {params.config:q} > {log} 2>&1"
