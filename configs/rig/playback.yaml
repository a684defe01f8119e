# Re-process a recorded session: frames and samples come from an existing file.
defaults:
  - common
  - _self_

name: playback
kind: playback
playback_path: ???
