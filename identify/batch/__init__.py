"""Test campaigns: many stored runs identified at once on a Dask cluster
(``identify batch``), one table of results, and trends across the runs
(``identify trend``).

jobs     -- which files a JOB argument names
tasks    -- one run -> one result dict (the function the workers call)
engine   -- submitting the tasks to Dask and collecting them as they finish
resume   -- the per-run result files, their keys, and what is already done
table    -- the campaign table (Parquet and CSV) built from the per-run files
progress -- the progress line
trend    -- change of the hinge across a campaign, with its test
"""
