# Chapter VI: at MCP 0/10/30 deg the stage presses the tip 0-4 mm on a soft and a hard surface,
# loading and unloading at 0.04, 0.1 and 0.2 Hz.
name: press
phases:
  - {kind: rest, duration_s: 3.0}
  - kind: press
    mcp_deg: [0.0, 10.0, 30.0]
    surfaces: [soft, hard]
    depth_mm: [0.0, 4.0]
    frequencies_hz: [0.04, 0.1, 0.2]
