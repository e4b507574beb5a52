"""Crazyflie guidance: the value function of an obstacle course, distilled to a tiny ONNX network."""
