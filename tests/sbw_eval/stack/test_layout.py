"""The kernel's layout: one declaration, indices derived and checked at import."""

import numpy as np
import pytest

from sbw_eval.stack import kernel as K
from sbw_eval.stack import layout as L
from sbw_eval.stack.controllers import N_SIG
from sbw_eval.stack.layout import Column, Layout

LAYOUTS = (L.CFG, L.IN, L.OUT, L.STATE)


@pytest.mark.parametrize("layout", LAYOUTS, ids=lambda lay: lay.name)
def test_every_entry_of_an_array_belongs_to_exactly_one_column(layout: Layout) -> None:
    owner = np.full(layout.size, -1)
    for i, col in enumerate(layout):
        start = layout[col.key]
        assert np.all(owner[start : start + col.width] == -1), col.key  # no overlap
        owner[start : start + col.width] = i
        for j, part in enumerate(col.parts):
            assert layout[part] == start + j
    assert np.all(owner >= 0)  # the widths sum to the array's size


def test_the_sizes_and_names_the_kernel_uses_are_the_declarations() -> None:
    sizes = (L.CFG.size, L.IN.size, L.OUT.size, L.STATE.size)
    assert (K.N_CFG, K.N_IN, K.N_OUT, K.N_KSTATE) == sizes
    assert K.OUT_NAMES == tuple(c.label for c in L.OUT) and len(K.OUT_NAMES) == K.N_OUT
    assert K.IN_NAMES[: K.N_DRIVER_IN] == ("driver_torque_nm", "target_angle_rad", "speed_mps",
                                           "mu", "rack_disturbance_nm")  # fmt: skip
    assert L.OUT_UNITS["rack_load_nm"] == "N·m"
    for layout in LAYOUTS:  # numba reads these as plain int globals of the kernel's module
        for key, index in layout.index.items():
            assert type(getattr(K, key)) is int and getattr(K, key) == index, key
    assert L.STATE.columns[-1].key == "K_ALIGN"
    assert K.K_LAST + K.N_OUT == K.K_HW_AGE and K.K_WS_SIG + N_SIG == K.K_EXC_MEAN


@pytest.mark.parametrize(
    ("columns", "message"),
    [
        ((Column("C_A"), Column("C_A")), "C_A repeated"),
        ((Column("X_A"),), "not prefixed"),
        ((Column("C_A", 0),), "width 0"),
        ((Column("C_A", 2, parts=("C_B", "C_C", "C_D")),), "more parts"),
        ((Column("C_A", parts=("C_A",)),), "C_A repeated"),
        ((Column("C_A", label="x"), Column("C_B", label="x")), "table column name is repeated"),
    ],
)
def test_a_bad_declaration_is_refused(columns: tuple[Column, ...], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Layout("test", "C_", columns)


def test_an_alias_missing_misbound_or_undeclared_fails_the_import() -> None:
    lay = Layout("test", "C_", (Column("C_A"), Column("C_B", 3, parts=("C_B0",))))
    assert (lay["C_A"], lay["C_B"], lay["C_B0"], lay.size) == (0, 1, 1, 4)
    lay.check_aliases({"C_A": 0, "C_B": 1, "C_B0": 1, "OTHER": 7})
    with pytest.raises(ImportError, match="C_B0 must be bound to 1"):
        lay.check_aliases({"C_A": 0, "C_B": 1})
    with pytest.raises(ImportError, match="C_B must be bound to 1"):
        lay.check_aliases({"C_A": 0, "C_B": 2, "C_B0": 1})
    with pytest.raises(ImportError, match="C_B must be bound to 1"):
        lay.check_aliases({"C_A": 0, "C_B": 1.0, "C_B0": 1})
    with pytest.raises(ImportError, match="C_C is not a declared column"):
        lay.check_aliases({"C_A": 0, "C_B": 1, "C_B0": 1, "C_C": 4})
    with pytest.raises(ValueError, match="one labelled entry"):
        lay.labels()
