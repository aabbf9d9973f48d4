"""The pneumatic pressure station (issue 6): serial protocol, filters and controller, plant, firmware
emulator, host client and the ``softtwin session`` recording loop."""
