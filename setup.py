"""Which packages the distribution holds, found rather than listed (the rest is in pyproject.toml).

A hand-kept list drifts: a package left off is missing from every non-editable install (a wheel,
``pip install .``, the Docker image) while an editable install still finds it. So every package
under ``bite/`` is found, the commands ``cli/`` install as ``bite_cli``, and the examples ``examples/``
as ``bite.examples`` (``bite example NAME DIR`` copies one out). pyproject.toml cannot say this in
its own table: it finds packages only where their folder name is their import name.
"""

from setuptools import find_namespace_packages, find_packages, setup

EXAMPLES = ["bite.examples", *(f"bite.examples.{p}" for p in find_namespace_packages("examples", exclude=["*__pycache__*"]))]

setup(
    packages=[*find_packages(include=["bite", "bite.*"]), "bite_cli", *EXAMPLES],
    package_dir={"bite_cli": "cli", "bite.examples": "examples"},
    package_data={"bite.monitor": ["static/*"], **{p: ["*.yaml", "*.yml", "*.md"] for p in EXAMPLES}},
)
