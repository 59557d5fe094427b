"""redins.core.lazy: a module declared at the top is imported at its first use, and an
optional extra that is missing is named when it is used."""

import subprocess
import sys

import pytest

from redins.core import lazy


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout


def test_not_imported_until_first_attribute():
    # a stdlib module that nothing here imports: its presence in sys.modules is the truth
    out = _run("import sys\nfrom redins.core import lazy\nm = lazy.module('xml.dom.minidom')\n"
               "print('xml.dom.minidom' in sys.modules, 'xml' in sys.modules, lazy.loaded(m))\n"
               "doc = m.parseString('<a/>')\n"
               "print('xml.dom.minidom' in sys.modules, lazy.loaded(m), doc.documentElement.tagName)\n")
    assert out.split("\n")[:2] == ["False False False", "True True a"]


def test_attributes_are_the_real_modules():
    import json

    m = lazy.module("json")
    assert m.dumps is json.dumps and m.loads is json.loads
    assert m.__name__ == "json" and lazy.loaded(m)
    assert lazy.loaded(json)  # a plain module counts as loaded


def test_missing_extra_is_named_at_first_use():
    m = lazy.module("redins_no_such_module_xyz", extra="logs")
    assert not lazy.loaded(m)  # declaring it costs nothing and raises nothing
    with pytest.raises(ImportError, match=r"optional extra 'logs' \(pip install 'redins\[logs\]'\)"):
        m.anything
    plain = lazy.module("redins_no_such_module_xyz")
    with pytest.raises(ModuleNotFoundError, match="redins_no_such_module_xyz"):
        plain.anything

