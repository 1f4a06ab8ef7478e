"""Drive an hgadapt FMU adapter class in-process, the way a master drives the FMU (tier 1 tests)."""

from pythonfmu.variables import Boolean, Integer, Real, String

from hgadapt.fmu.controller import ControllerSlave
from hgadapt.fmu.plant import PlantSlave
from hgadapt.fmu.reference import ReferenceSlave

BASES = {"controller": ControllerSlave, "plant": PlantSlave, "reference": ReferenceSlave}


class Driver:
    """A slave instance with name-based set/get and its log messages."""

    def __init__(self, prep, kind, folder, name="t"):
        prep.stage(kind, folder)
        cls = type(prep.class_name(kind), (BASES[kind],), {"data_file": f"{prep.module(kind)}.json"})
        self.s = cls(instance_name=name, resources=str(folder))
        self.vr = {v.name: vr for vr, v in self.s.vars.items()}

    def set(self, **values):
        for name, value in values.items():
            var = self.s.vars[self.vr[name]]
            setter = {Real: self.s.set_real, Integer: self.s.set_integer, Boolean: self.s.set_boolean,
                      String: self.s.set_string}[type(var)]
            setter([self.vr[name]], [value])

    def get(self, *names):
        out = []
        for name in names:
            var = self.s.vars[self.vr[name]]
            getter = {Real: self.s.get_real, Integer: self.s.get_integer, Boolean: self.s.get_boolean,
                      String: self.s.get_string}[type(var)]
            out.append(getter([self.vr[name]])[0])
        return out if len(out) > 1 else out[0]

    def init(self, t0=0.0, **params):
        self.s.setup_experiment(t0)
        self.s.enter_initialization_mode()
        self.set(**params)
        self.s.exit_initialization_mode()
        return self

    def step(self, t, h):
        return self.s.do_step(t, h)

    def messages(self, status=None):
        return [m.msg for m in self.s.log_queue if status is None or int(m.status) == status]
