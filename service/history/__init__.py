"""History at plant scale: exact rollups, the bucket planner, partitions, retention, export.

- :mod:`levels`: the rollup resolutions (5 s, 10 s, 1 min, 10 min, 1 h) and their tables;
- :mod:`rollups`: the ingest hook that keeps them exact, and the set-based rebuild;
- :mod:`planner`: a bucketed query answered from the coarsest rollup that fits each piece;
- :mod:`partitions`: PostgreSQL's daily range partitions of ``readings``;
- :mod:`retention`: the policy per resolution, applied in bounded steps;
- :mod:`export`: readings out as CSV in constant memory; :mod:`backup`: SQLite's online backup.
"""
