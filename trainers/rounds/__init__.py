"""Procedures built on the methods, each a loop of fits or collections around a trained model.

* [`discovery`][trainers.rounds.discovery]: how many primitives a dataset needs beyond a library (one PICO fit per
  candidate count of gap primitives), and growing the library by the chosen ones;
* [`dagger`][trainers.rounds.dagger]: DAgger rounds (the learner acts, the scripted expert labels), aggregate, retrain;
* [`dart`][trainers.rounds.dart]: the DART covariance matched to a learner's own action errors, for the next collection.
"""
