"""Command line: the edge of the package, where Hydra and argument parsing live.

Enters: command-line overrides and conf/. Leaves: run directories (:mod:`tacmc.results`),
a gathered dataset per sweep, trained NN weights.

* :mod:`app` — ``python -m tacmc`` (one study cell or a ``-m`` sweep); every cell is
  validated before anything runs (:func:`app.preflight`);
* :mod:`sweep` — the Hydra callback that logs each job's JAX set-up and gathers a sweep;
* :mod:`train_nnkf` — ``python -m tacmc.cli.train_nnkf``, the NN-aided KF's training.
"""
