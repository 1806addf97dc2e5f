"""Mock MAVLink vehicles for tests and demos: ``fleet.MockFleet``, ``vehicle.MockVehicle``, ``faults.Faults``.

They speak the vehicle side of the mission / fence / rally, parameter and command protocols with
the behaviour recorded from the real autopilots (PX4 and ArduPilot personalities, checked by
``tests/sitl_mocks/test_conformance.py``) and fly what they are given with a kinematic model, in
simulated time. They are independent of the code they test: stock pymavlink on sockets of their
own, their own item storage and geodesy, nothing imported from ``gcs`` or ``planner``.
"""
