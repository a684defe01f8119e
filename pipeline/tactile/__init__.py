"""The tactile pad's jobs: the tilt fit (:mod:`.tilt_fit`) and the stick / slip report
(:mod:`.report`), with their typed settings (:mod:`.settings`). See docs/controllers.md."""
