"""Episode viewers: `viz.rerun_episode` logs episodes to a Rerun recording (needs the `viz` extra)."""
