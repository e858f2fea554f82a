"""vtt.hardware: the bf16 units read from the CPU's flags, and the bf16 setting resolved."""

import pytest

from vtt.hardware import cpu_bf16_units, cpu_flags, resolve_bf16

ZEN5 = "processor\t: 0\nvendor_id\t: AuthenticAMD\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16\n"
XEON = "processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512bw avx512_vnni\n"
SAPPHIRE = "flags\t\t: avx512f amx_bf16 amx_tile amx_int8\n"
ARM = "processor\t: 0\nFeatures\t: fp asimd bf16\n"


def test_flags_are_read_from_the_first_flags_line():
    assert {"avx2", "avx512_bf16"} <= cpu_flags(ZEN5)
    assert cpu_flags("no flags here") == set()


@pytest.mark.parametrize(("text", "units"), [(ZEN5, True), (SAPPHIRE, True), (XEON, False),
                                             (ARM, False), ("", False)])
def test_bf16_units_need_avx512_bf16_or_amx(text, units):
    assert cpu_bf16_units(text) is units


def test_resolve_bf16():
    assert resolve_bf16(True) is True and resolve_bf16("on") is True
    assert resolve_bf16(False) is False and resolve_bf16("off") is False
    assert resolve_bf16("auto", "cpu") is cpu_bf16_units()
    with pytest.raises(ValueError, match="auto, on, off"):
        resolve_bf16("yes")
