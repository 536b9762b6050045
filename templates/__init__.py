"""The Jinja2 templates of the C backend (``c/``), package data of ``gimbalgen.templates``.

This folder stays at the top level of the repository; pyproject.toml maps it into the package
so that it ships inside the wheel and resolves the same way in a checkout.
"""
