"""Dataset builds: recipes, per-scene jobs, targets, the index writer and the runners.

The seam for runners is ``scene_job.build_scene`` / ``scene_is_complete``
and ``output.prepare_output`` / ``IndexWriter``;
``runner.run_build`` drives them for the local pool (``local``), a Dask
cluster (``distributed``) and shards (``shard``; docs/scale-out.md).
"""
