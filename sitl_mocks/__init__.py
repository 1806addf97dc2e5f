"""Mock MAVLink vehicles for tests and demos: ``fleet.MockFleet``, ``vehicle.MockVehicle``, ``faults.Faults``.

They speak the vehicle side of the mission / fence / rally protocols (PX4 and ArduPilot personalities)
and fly what they are given with a kinematic model, in simulated time. They use the transports of
``gcs.mavlink.transport`` so the GCS and the mocks share one wire format.
"""
