"""The `nbv` command: launch, replay, make-scenes, reconstruct, bench, experiment."""
