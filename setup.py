"""The package layout of the wheel (the metadata is pyproject.toml's).

The repository's ``app/`` folder is installed as ``csfilter_app`` and ``static/`` as its package
data ``csfilter_app/static``: no generic top-level name (``app``) lands in site-packages, and the
dashboard's files travel with the wheel. The package lists are found here, so a new subpackage of
either needs no edit (pyproject.toml cannot map a folder to another name and find its packages).
"""

from setuptools import find_packages, setup

APP = "csfilter_app"

setup(
    packages=[
        *find_packages(include=["csfilter", "csfilter.*"]),
        *(APP + name[len("app") :] for name in find_packages(include=["app", "app.*"])),
        f"{APP}.static",
    ],
    package_dir={APP: "app", f"{APP}.static": "static"},
    package_data={"csfilter": ["py.typed"], f"{APP}.static": ["*.*"]},
)
