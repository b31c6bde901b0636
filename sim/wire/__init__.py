"""Wire formats shared by the vehicle and the companion: the project's MAVLink dialect,
the DroneCAN codec, the python-can loopback bus, ``.tlog`` files and signing-key rules."""
