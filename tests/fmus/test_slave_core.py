"""The FMU classes' shared plumbing (fmus/common/core.py) in process: the setter of a batch of inputs
and the checks it keeps."""
import math

import pytest

from fmus.common.core import attr_setter
from fmus.velocity_pid.VelocityPid import VelocityPid


def test_attr_setter_sets_each_name_and_refuses_what_is_not_an_attribute_name():
    class O:
        pass

    o = O()
    attr_setter(("a", "b", "c"))(o, [1.0, 2.0, 3.0])
    assert (o.a, o.b, o.c) == (1.0, 2.0, 3.0)
    attr_setter(("a",))(o, (4.0,))
    assert o.a == 4.0
    with pytest.raises(ValueError):  # one value for each name, no fewer
        attr_setter(("a", "b"))(o, [1.0])
    for names in (("x.y",), ("class",), ("a b",), ()):
        with pytest.raises(ValueError, match="attribute names expected"):
            attr_setter(names)


def _pid():
    s = VelocityPid(instance_name="pid", resources=".", visible=False)
    s.setup_experiment(0.0, None, None)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def test_batch_of_inputs_is_set_and_a_non_finite_one_refused_with_its_name():
    s = _pid()
    vr = [s._vr_by_name[n] for n in ("V", "V_cmd")]
    s.set_real(vr, [7900.0, 8200.0])
    assert (s.V, s.V_cmd) == (7900.0, 8200.0)
    s.set_real(vr, [math.nan, 8300.0])  # the slow path: V refused with its name, V_cmd taken
    assert s.V == 7900.0 and s.V_cmd == 8300.0
    assert "V = nan" in s._bad_inputs["V"]
    assert s.do_step(0.0, 0.01) is False  # refused while V is not finite
    s.set_real(vr, [7950.0, 8300.0])
    assert not s._bad_inputs and s.V == 7950.0
    assert s.do_step(0.0, 0.01) is True
