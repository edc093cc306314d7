# Stage 6: the label report, the appendix's figures drawn from the shards
# (results/report/index.html, one self-contained page, plus the PNGs), and the same
# figures in Snakemake's own report:
#   snakemake --report report.html
# Drawn with matplotlib (Agg: no display, no GPU); see forcelabel.report.


report: "../report/workflow.rst"


rule report:
    input:
        samples=all_shard_files("samples"),
        contacts=all_shard_files("contacts"),
        scenes=report_scenes,
        metrics=f"{RESULTS}/metrics/dataset/summary.json",
    output:
        page=report(f"{REPORT}/index.html", caption="../report/page.rst", category=REPORT_CATEGORY),
        histogram=report(
            f"{REPORT}/displacement_histogram.png",
            caption="../report/displacement_histogram.rst",
            category=REPORT_CATEGORY,
            subcategory="Displacements (Fig. 5)",
        ),
        density=report(
            f"{REPORT}/normal_force_density.png",
            caption="../report/normal_force_density.rst",
            category=REPORT_CATEGORY,
            subcategory="Forces (Figs. 2, 3)",
        ),
        parts=report(
            f"{REPORT}/part_forces.png",
            caption="../report/part_forces.rst",
            category=REPORT_CATEGORY,
            subcategory="Forces (Figs. 2, 3)",
        ),
        gallery=report(
            f"{REPORT}/gallery.png",
            caption="../report/gallery.rst",
            category=REPORT_CATEGORY,
            subcategory="Gallery (Fig. 6)",
        ),
        samples=report(
            directory(f"{REPORT}/gallery"),
            patterns=["{sample}.png"],
            caption="../report/gallery_sample.rst",
            category="Gallery samples",
            labels={"sample": "{sample}"},
        ),
        sweeps=report(
            f"{REPORT}/sweeps.png",
            caption="../report/sweeps.rst",
            category=REPORT_CATEGORY,
            subcategory="Sweep",
        ),
        failures=report(
            f"{REPORT}/failures.png",
            caption="../report/failures.rst",
            category=REPORT_CATEGORY,
            subcategory="Failures",
        ),
        failures_table=report(
            f"{REPORT}/failures.tsv",
            caption="../report/failures_table.rst",
            category=REPORT_CATEGORY,
            subcategory="Failures",
        ),
        statistics=f"{REPORT}/statistics.json",
    params:
        labels=f"{RESULTS}/labels",
        scenes=f"{RESULTS}/scenes",
        out=folder("output", "page"),
        config=report_config(),
    message:
        job_message("the label report, {output.page}")
    threads: rule_threads("report")
    resources:
        mem_mb=mem_mb("report"),
        runtime=runtime_min("report"),
    log:
        f"{RESULTS}/logs/report.log",
    benchmark:
        f"{RESULTS}/benchmarks/report.tsv"
    shell:
        "forcelabel report --labels {params.labels} --scenes {params.scenes} --out {params.out}"
        " --metrics 'dataset grasps={input.metrics}' --config-json {params.config:q} > {log} 2>&1"
