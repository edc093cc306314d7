# forcelabel's default Snakemake profile (read by snakemake on its own).
# Every stage writes its outputs beside their destination and renames them into
# place, so a job cut off by a kill is safe to rerun: do it without asking.
rerun-incomplete: true
# While jobs run, Snakemake looks at the ready jobs again once per timespan of this
# rate limit, stat-ing every input of each: at its default (100/1s) that costs the
# main process half a core on a large manifest (.test/demo-large, docs/scaling.md).
# The same average rate over a 10 s span looks ten times less often; a finished job
# still starts the next at once.
max-jobs-per-timespan: "1000/10s"
