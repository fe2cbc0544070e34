"""AddClass as a job: the teaching front admits it, the runner queues it per model, a worker process
trains, ``add_class`` evaluates, calibrates, gates and commits the version."""
