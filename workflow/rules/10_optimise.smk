# Stage 10: the optimisation rule. `snakemake -j2 optimise` trains if needed, then for
# each test object (the training split's held-out objects, or optimise.objects, and
# any optimise.meshes) generates optimise.rotations x optimise.draws grasps by the
# force-aware method and by the paper's baseline, labels them by the dataset's own
# physics, scores them by the field's metrics and reports them beside the dataset's
# own grasps: results/optimise/ (report/index.html). With optimise.w_pene_sweep, each
# method again at each of those penetration weights (results/optimise/w_pene/<w>/),
# drawn in the report as SD against PD and IV. A job per object: an interrupted run
# resumes at the objects not done.


rule optimise_object:
    input:
        model=f"{MODEL}/model.pt",
        mesh=optimise_mesh,
        hulls=optimise_hulls,
    output:
        grasps=f"{OPTIMISE}/grasps/{{object}}.parquet",
        swept=expand(f"{OPTIMISE}/{{folder}}/grasps/{{{{object}}}}.parquet", folder=OPTIMISE_SWEEP),
        manifests=expand(f"{OPTIMISE}/{{method}}/manifest/{{{{object}}}}.tsv", method=OPTIMISE_METHOD_FOLDERS),
        samples=expand(f"{OPTIMISE}/{{method}}/labels/samples/{{{{object}}}}.parquet", method=OPTIMISE_METHOD_FOLDERS),
        contacts=expand(f"{OPTIMISE}/{{method}}/labels/contacts/{{{{object}}}}.parquet",
                        method=OPTIMISE_METHOD_FOLDERS),
    params:
        config=optimise_config(),
        model=folder("input", "model"),
        out=folder("output", "grasps", up=2),
    message:
        job_message("optimise grasps (log: {log})", wildcards=("object",))
    threads: rule_threads("optimise_object")
    resources:
        mem_mb=mem_mb("optimise_object"),
        runtime=runtime_min("optimise_object"),
    log:
        f"{RESULTS}/logs/optimise/{{object}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/optimise/{{object}}.tsv"
    shell:
        "forcelabel optimise --model {params.model} --object-id {wildcards.object} --mesh {input.mesh:q}"
        " --hulls {input.hulls} --out {params.out} --threads {threads} --config-json {params.config:q}"
        " 2>&1 | tee {log}"


rule optimise_metrics:
    input:
        manifest=f"{OPTIMISE}/{{method}}/manifest/{{object}}.tsv",
        samples=f"{OPTIMISE}/{{method}}/labels/samples/{{object}}.parquet",
        hulls=optimise_hulls,
    output:
        metrics=f"{OPTIMISE}/{{method}}/metrics/grasps/{{object}}.parquet",
    params:
        config=metrics_config(),
        hulls=OBJECT_HULLS_DIR,
    message:
        job_message("grasp metrics of generated grasps", wildcards=("method", "object"))
    threads: rule_threads("optimise_metrics")
    resources:
        mem_mb=mem_mb("optimise_metrics"),
        runtime=runtime_min("optimise_metrics"),
    log:
        f"{RESULTS}/logs/optimise_metrics/{{method}}/{{object}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/optimise_metrics/{{method}}/{{object}}.tsv"
    shell:
        "forcelabel grasp-metrics --manifest {input.manifest} --hulls {params.hulls} --samples {input.samples}"
        " --out {output.metrics} --threads {threads} --config-json {params.config:q} > {log} 2>&1"


rule optimise_summary:
    input:
        parts=lambda wildcards: optimise_parts(wildcards.method)(wildcards),
    output:
        summary=f"{OPTIMISE}/{{method}}/metrics/summary.json",
    params:
        config=metrics_config(),
    message:
        job_message("grasp metrics summary of generated grasps", wildcards=("method",))
    threads: rule_threads("optimise_summary")
    resources:
        mem_mb=mem_mb("optimise_summary"),
        runtime=runtime_min("optimise_summary"),
    log:
        f"{RESULTS}/logs/optimise_summary/{{method}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/optimise_summary/{{method}}.tsv"
    shell:
        "forcelabel grasp-metrics-summary --metrics {input.parts} --out {output.summary}"
        " --config-json {params.config:q} > {log} 2>&1"


rule optimise_report:
    input:
        dataset=f"{METRICS}/dataset/summary.json",
        force_aware=f"{OPTIMISE}/force_aware/metrics/summary.json",
        baseline=f"{OPTIMISE}/baseline/metrics/summary.json",
        swept=expand(f"{OPTIMISE}/{{method}}/metrics/summary.json",
                     method=OPTIMISE_METHOD_FOLDERS[len(OPTIMISE_METHODS):]),
        samples=lambda wildcards: [f"{OPTIMISE}/force_aware/labels/samples/{o}.parquet" for o in optimise_objects()],
    output:
        page=f"{OPTIMISE}/report/index.html",
    params:
        labels=f"{OPTIMISE}/force_aware/labels",
        scenes=f"{OPTIMISE}/force_aware/scenes",
        out=folder("output", "page"),
        config=report_config(),
        sweep=penetration_sweep_args(),
    message:
        job_message("the optimisation report, {output.page}")
    threads: rule_threads("optimise_report")
    resources:
        mem_mb=mem_mb("optimise_report"),
        runtime=runtime_min("optimise_report"),
    log:
        f"{RESULTS}/logs/optimise_report.log",
    benchmark:
        f"{RESULTS}/benchmarks/optimise_report.tsv"
    shell:
        "forcelabel report --labels {params.labels} --scenes {params.scenes} --out {params.out}"
        " --title 'forcelabel generated grasps' --metrics 'dataset grasps={input.dataset}'"
        " 'force-aware={input.force_aware}' 'baseline={input.baseline}'{params.sweep}"
        " --config-json {params.config:q} > {log} 2>&1"


rule optimise:
    input:
        rules.optimise_report.output.page,
