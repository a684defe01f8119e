"""Controllers fed by the live estimator on a rig (thesis ch. V-VI): the shared fixed-rate loop
(:mod:`~rig.controllers.feedback.loop`), posture control and contact-force control. See
docs/controllers.md, "Estimator-fed loops".
"""
