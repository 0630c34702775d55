"""The running layer: fitting runs on devices, sweeps, checkpoints and results on disk.

Host-side Python around the jitted programs of ``carryjax.learn``: ``io`` (atomic files),
``tiles`` (where the runs sit on the devices), ``cache`` (compiled programs kept on disk),
``checkpoint``, ``fit`` (the chunk loop, progress, resume), ``results`` (a run's arrays
and provenance, written and read back), ``workers`` and ``utilisation`` (a sweep's parts
in worker processes, its steps against the full rate), ``sweep`` (sweep files and the
``sweep`` command), ``train_command`` (the ``train`` command).
"""
