"""One MCAP file per session: the format (:mod:`~pipeline.recording.records`), its writer, its
reader and the playback rig that replays it.

``from pipeline.recording import RecordingWriter, read_recording`` is the usual entry point.
"""

from pipeline.recording.reader import FrameRecord, Recording, read_recording
from pipeline.recording.records import RecordingError
from pipeline.recording.writer import RecordingInterrupted, RecordingWriter, finish_on_signals

__all__ = [
    "FrameRecord",
    "Recording",
    "RecordingError",
    "RecordingInterrupted",
    "RecordingWriter",
    "finish_on_signals",
    "read_recording",
]
