"""A user's own drivers, known to rigctl only through the ``rigctl.drivers`` entry
point group (tests/test_rig_registry.py writes the ``*.dist-info`` that declares them)."""

from rigctl.drivers import FunctionGenerator, Identity


class StubGenerator(FunctionGenerator):
    """A 33500B driver that says who it is: proves the registry picked it."""

    opened = 0

    @classmethod
    def open(cls, resource, **kw):
        cls.opened += 1
        return super().open(resource, **kw)

    def identify(self) -> Identity:
        real = super().identify()
        return Identity("stubco", "STUB-GEN", real.serial, "entry point")


class LaserOnly(FunctionGenerator):
    ROLE = "laser"
