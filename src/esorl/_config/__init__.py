"""Experiments as data: the TOML schema, the built :class:`~esorl.Experiment` record, the loader
and the preconditioning remedy (a configuration transform). Nothing here runs a loop."""
