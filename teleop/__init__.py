"""The pilot's teleop app: gamepad flight over cflib with safety-guided disturbance."""
