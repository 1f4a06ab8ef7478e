"""Reference FMU of Example 3: Kanellakopoulos-Kokotovic-Morse (1991) third-order plant.

A thin adapter: the FMI plumbing is hgadapt.fmu.slave, the model hgadapt.fmu.reference;
``hgadapt build`` writes reference_example3.json (the model's data) into the FMU's resources.
"""

from hgadapt.fmu.reference import ReferenceSlave as Fmi2Slave  # pythonfmu finds the model class by "(Fmi2Slave)"

# pythonfmu 0.7.0's loader releases one reference to this module's namespace per instantiation
# too many; this one keeps it alive (see hgadapt.fmu.slave).
_namespace = globals()


class ReferenceExample3(Fmi2Slave):
    data_file = "reference_example3.json"
