# Stage 8: train the force-aware cVAE on the points shards (docs/method.md 8) and evaluate
# it on the held-out objects: results/model/ (model.pt, config.json, metrics.json,
# loss.png, eval.json, report/index.html).
#
#   snakemake -j2 train      label the dataset if needed, train, evaluate
#
# The training state is saved after every epoch (work/train/state.pt, not an output,
# so an interrupted job does not lose it): the same command resumes after the last
# completed epoch. The progress bar and the log go to the terminal and to the log.


checkpoint train_model:
    input:
        points=points_shards,
    output:
        model=f"{MODEL}/model.pt",
        config=f"{MODEL}/config.json",
        metrics=f"{MODEL}/metrics.json",
        curve=f"{MODEL}/loss.png",
    params:
        config=train_config(),
        epochs=job_requests.train_epochs(SETTINGS),
        out=folder("output", "model"),
        state=f"{WORK}/train/state.pt",
    message:
        job_message("train the cVAE, {output.model} (log: {log})", gpu=True)
    threads: rule_threads("train_model")
    resources:
        mem_mb=mem_mb("train_model"),
        runtime=runtime_min("train_model"),
        gpu=SETTINGS.resources.train_gpus,
    log:
        f"{RESULTS}/logs/train.log",
    benchmark:
        f"{RESULTS}/benchmarks/train.tsv"
    shell:
        "forcelabel train --points {input.points} --out {params.out} --state {params.state}"
        " --epochs {params.epochs} --threads {threads} --config-json {params.config:q}"
        " 2>&1 | tee {log}"


rule evaluate_model:
    input:
        model=f"{MODEL}/model.pt",
        points=points_shards,
    output:
        eval=f"{MODEL}/eval.json",
    params:
        model=folder("input", "model"),
        config=SETTINGS.as_json("evaluate"),
    message:
        job_message("evaluate the model, {output.eval}")
    threads: rule_threads("evaluate_model")
    resources:
        mem_mb=mem_mb("evaluate_model"),
        runtime=runtime_min("evaluate_model"),
    log:
        f"{RESULTS}/logs/evaluate.log",
    benchmark:
        f"{RESULTS}/benchmarks/evaluate.tsv"
    shell:
        "forcelabel evaluate --model {params.model} --points {input.points}"
        " --out {output.eval} --threads {threads} --config-json {params.config:q} 2>&1 | tee {log}"


rule model_report:
    input:
        model=f"{MODEL}/model.pt",
        eval=f"{MODEL}/eval.json",
        points=points_shards,
    output:
        page=f"{MODEL}/report/index.html",
    params:
        model=folder("input", "model"),
        out=folder("output", "page"),
    message:
        job_message("the model's report, {output.page}")
    threads: rule_threads("model_report")
    resources:
        mem_mb=mem_mb("model_report"),
        runtime=runtime_min("model_report"),
    log:
        f"{RESULTS}/logs/model_report.log",
    benchmark:
        f"{RESULTS}/benchmarks/model_report.tsv"
    shell:
        "forcelabel model-report --model {params.model} --points {input.points} --out {params.out}"
        " --threads {threads} 2>&1 | tee {log}"


rule train:
    input:
        f"{MODEL}/model.pt",
        f"{MODEL}/config.json",
        f"{MODEL}/metrics.json",
        f"{MODEL}/loss.png",
        rules.evaluate_model.output.eval,
        rules.model_report.output.page,
