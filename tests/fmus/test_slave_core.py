"""The FMU classes' shared plumbing (fmus/common/core.py) in process: the setter of a batch of inputs
and the checks it keeps."""
import math

import pytest

from fmus.common.core import attr_setter, attrs_getter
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


def test_do_step_fast_path_refuses_what_the_checks_refuse():
    s = _pid()
    s.setup_experiment(0.0, 0.05, None)
    assert s.do_step(0.0, 0.01) is True
    assert s.do_step(0.01 + 1e-13, 0.01) is True  # the importer's time in the last bits: taken
    for t, h, why in ((0.5, 0.01, "expected the FMU's current time"), (0.02, 0.0, "expected a finite value > 0"),
                      (0.02, math.inf, "expected a finite value > 0"), (math.nan, 0.01, "expected a finite value"),
                      (0.02, 0.04, "after the stop time")):
        before = (s.time, s.I, s.x_f, s.r.tolist())
        assert s.do_step(t, h) is False
        assert why in s._get_log_queue()[-1].msg
        assert (s.time, s.I, s.x_f, s.r.tolist()) == before  # a refused step leaves the FMU as it was
    assert s.do_step(0.02, 0.03) is True  # ends at the stop time


def test_attrs_getter_reads_instance_attributes_and_falls_back_for_class_ones():
    class O:
        @property
        def p(self):
            return 5.0

    o = O()
    o.a, o.b = 1.0, 2.0
    get = attrs_getter(o, ("a", "b"))
    o.a = 3.0
    assert get() == (3.0, 2.0) and attrs_getter(o, ("b",))() == (2.0,) and attrs_getter(o, ())() == ()
    assert attrs_getter(o, ("a", "p"))() == (3.0, 5.0)  # a property: getattr
    assert attrs_getter(o, ("p",))() == (5.0,)


def test_each_fmu_class_holds_the_step_callbacks_in_its_own_dict():
    from fmus.common.slave import CoSimSlave
    from fmus.gndsc_controller.GndscController import GndscController
    from fmus.hfv_plant.HfvPlant import HfvPlant

    class Sub(HfvPlant):
        def do_step(self, current_time, step_size):
            return super().do_step(current_time, step_size)

    assert CoSimSlave._STEP_CALLBACKS == ("get_real", "set_real", "do_step")
    for cls in (HfvPlant, GndscController, VelocityPid, Sub):
        for name in CoSimSlave._STEP_CALLBACKS:
            own = vars(cls)[name]
            assert own is (Sub.__dict__["do_step"] if (cls, name) == (Sub, "do_step") else getattr(CoSimSlave, name))
    s = _pid()
    assert s.do_step(0.0, 0.01) is True and s.get_real([s._vr_by_name["V_r"]])[0] == s.V_r


def test_the_tuple_update_outputs_returns_is_what_the_outputs_are_set_to():
    # each FMU returns its outputs as one tuple (in returned_outputs order); the values read are
    # that tuple and the attributes hold the same values
    from fmus.gndsc_controller.GndscController import GndscController
    from fmus.hfv_plant.HfvPlant import HfvPlant
    from fmus.velocity_pid.VelocityPid import VelocityPid

    for cls in (HfvPlant, GndscController, VelocityPid):
        s = cls(instance_name="x", resources="", visible=False)
        s.setup_experiment(0.0, 10.0, None)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        for k in range(3):
            assert s.do_step(0.01 * k, 0.01)
            outs = [v for v in s.vars.values() if v.causality.name == "output"]
            got = s.get_real([v.value_reference for v in outs])
            assert got == [getattr(s, v.name) for v in outs], cls.__name__
            if cls.returned_outputs is not None:
                assert s._good == tuple(getattr(s, n) for n in cls.returned_outputs), cls.__name__
        assert not [m.msg for m in s._get_log_queue()]


def test_returned_outputs_must_name_each_output_once():
    from fmus.velocity_pid.VelocityPid import VelocityPid

    class Bad(VelocityPid):
        returned_outputs = ("Phi", "V_r")

    s = Bad(instance_name="x", resources="", visible=False)
    with pytest.raises(ValueError, match="returned_outputs .* must name each output once"):
        s._structure()


def test_a_state_taken_after_steps_goes_on_in_a_fresh_instance():
    # FMI lets a state serialized by one instance be set into another: the fresh one has never
    # evaluated its outputs, yet reads and steps on exactly as the first
    from fmus.gndsc_controller.GndscController import GndscController
    from fmus.hfv_plant.HfvPlant import HfvPlant

    for cls in (HfvPlant, GndscController, VelocityPid):
        a, b = (cls(instance_name=n, resources="", visible=False) for n in "ab")
        a.setup_experiment(0.0, 10.0, None)
        a.enter_initialization_mode()
        a.exit_initialization_mode()
        for k in range(3):
            assert a.do_step(0.01 * k, 0.01)
        b.setup_experiment(0.0, 10.0, None)
        b._set_fmu_state(a._get_fmu_state())
        vrs = [v.value_reference for v in a.vars.values() if v.causality.name == "output"]
        assert b.get_real(vrs) == a.get_real(vrs), cls.__name__
        assert b.do_step(0.03, 0.01) and a.do_step(0.03, 0.01)
        assert b.get_real(vrs) == a.get_real(vrs), cls.__name__
        assert not [m.msg for m in b._get_log_queue()]
