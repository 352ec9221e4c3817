"""One module per experiment; each exposes ``run(params, run_dir) -> metrics``."""
