"""Build hook: ship the app's configs inside the package.

The configs have one source, the top-level ``conf/`` (a clone and an editable install read it
there). A wheel has no top level, so building one copies ``conf/`` into the built package as
``torchfield/conf/``, where ``torchfield.app.main.config_dir`` finds it after ``pip install .``.
Everything else about the package is declared in ``pyproject.toml``.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


class build_py_with_conf(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return  # an editable install reads the top-level conf/ in place
        src, dest = HERE / "conf", Path(self.build_lib) / "torchfield" / "conf"
        if not (src / "config.yaml").is_file():
            raise SystemExit(f"building torchfield needs its configs: no {src / 'config.yaml'}")
        if dest.exists():
            shutil.rmtree(dest)
        shutil.copytree(src, dest, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".*"))


setup(cmdclass={"build_py": build_py_with_conf})
