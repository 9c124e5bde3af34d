"""Dataset builds: recipes, per-scene jobs, targets, manifests and the runners.

The seam for runners is ``scene_job.build_scene`` / ``scene_is_complete``
and ``manifest.prepare_output`` / ``write_manifest`` / ``read_manifest``;
``runner.run_build`` drives them for the local pool (``local``), a Dask
cluster (``distributed``) and shards (``shard``; docs/scale-out.md).
"""
