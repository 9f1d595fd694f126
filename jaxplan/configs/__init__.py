"""The configs shipped with the package (``--config=NAME`` or ``--config=configs/NAME.py``).

Each module's ``get_config()`` returns an ``ml_collections.ConfigDict``; ``default.py`` has a
one-line comment with the unit of every field it sets (the fields that set ``EnvParams`` have
theirs in the table of ``jaxplan/params.py``). :func:`jaxplan.config.load` finds them by bare
name, so they work from a checkout and from an installed wheel alike.
"""
