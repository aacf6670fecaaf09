"""Stages: thin wrappers (run-folder I/O and calls), one `main(config, run_dir, overwrite=False) -> Path` each."""
