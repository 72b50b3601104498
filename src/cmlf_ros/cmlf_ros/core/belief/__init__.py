"""The published belief (DESIGN.md section 10): evidence accumulators, their learned read-out
and the gated fusion with the CMLF read-out. ROS-free; numpy only."""
from .evidence import EVIDENCE_NAMES, NUM_EVIDENCE, EpisodeEvidence, episode_evidence
from .fusion import BeliefStep, PublishedBelief
from .look_evidence import superquadric_vector
from .readout import PROPERTY_NAMES, EvidenceReadout
from .tracker import BeliefTracker, belief_over_episode, prior_std_floor

__all__ = ["EVIDENCE_NAMES", "NUM_EVIDENCE", "EpisodeEvidence", "episode_evidence", "BeliefStep",
           "PublishedBelief", "superquadric_vector", "PROPERTY_NAMES", "EvidenceReadout", "BeliefTracker",
           "belief_over_episode", "prior_std_floor"]
