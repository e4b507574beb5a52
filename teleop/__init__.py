"""The pilot's teleop app: gamepad flight over cflib with safety-guided disturbance."""

import os as _os

# pygame prints a banner on import; the teleop app has its own output.
_os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
