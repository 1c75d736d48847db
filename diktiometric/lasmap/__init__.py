"""LASMAP, the paper's first representation agent (section 2): the laser's diktiometric side.

``features`` and ``views`` are *Model* (a scan → corners, chains, ending corners = a local
view); ``matching`` is *Match* (self-location: corner hypotheses verified by an EKF, ICP
beside it); ``merging`` is *Merge* (topology, then the paper's Markov WLS, the classical EKF
fusion, or the factor-graph place).
"""
