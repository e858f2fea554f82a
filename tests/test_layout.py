"""The services folder keeps the shape issue 33 asked for: a few modules at its top, the
rest in packages by part, and no module too long to read in one sitting."""

from __future__ import annotations

from pathlib import Path

SERVICES = Path(__file__).resolve().parents[1] / "services"
MAX_TOP_MODULES = 8  # besides __init__.py
MAX_LINES = 400


def test_services_has_at_most_eight_modules_at_its_top():
    top = sorted(p.name for p in SERVICES.glob("*.py") if p.name != "__init__.py")
    assert len(top) <= MAX_TOP_MODULES, top


def test_no_services_module_is_over_400_lines():
    long = {str(p.relative_to(SERVICES)): n for p in SERVICES.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, long


def test_every_services_package_says_what_it_holds():
    for init in SERVICES.rglob("__init__.py"):
        assert init.read_text().lstrip().startswith('"""'), init



def test_the_services_tests_mirror_the_services_packages():
    """tests/services/<part>/ holds the tests of services/<part>/ (tests of vtt/ live
    outside tests/services/)."""
    tests = SERVICES.parent / "tests" / "services"
    folders = sorted(p.name for p in tests.iterdir() if p.is_dir() and p.name != "__pycache__")
    assert folders, tests
    assert [f for f in folders if not (SERVICES / f / "__init__.py").exists()] == []
