"""Dataset builds: recipes, per-scene jobs, targets, manifests and the local runner.

The seam for other runners is ``scene_job.build_scene`` / ``scene_is_complete``
and ``manifest.prepare_output`` / ``write_manifest`` / ``read_manifest``.
"""
