"""softtwin: live 3D twins of sensorized soft robots, recordable and replayable."""
