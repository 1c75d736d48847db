"""The DAAR architecture of EXPLORER (paper, section 4): a blackboard, one-to-one message
queues, a deterministic scheduler, and the agents — LASER, SONAR, LASMAP, SONMAP, EXPLORER,
PP, MOVE, GUIEX — with the Proposal Mechanism (``negotiation``) by which the representation
agents agree where the robot goes next (docs/explore.md)."""
