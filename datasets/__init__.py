"""The bundled datasets as package data (``socialav.datasets``); the data card is README.md.

Read them through ``importlib.resources.files("socialav.datasets")`` (what
``socialav.pipeline.run_all.bundled_datasets`` does), so they are found from any folder after
``pip install .`` as well as in a checkout. Regenerate them with
``python -m socialav.pipeline.make_datasets --out datasets``.
"""
