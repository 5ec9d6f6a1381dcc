"""What a session asks for: trajectories, the protocol file format, expansion, the built-ins.

    from protocols import load_protocol
    expanded = load_protocol("suit-study").expand(participant_number=3)
    for trial in expanded.trials:
        trial.reference_at(t_s)   # deg, N or m/s, t from the trial's start

This package depends on nothing else of exoconsole.
"""
from protocols.expansion import ExpandedProtocol
from protocols.library import BUILTIN_DIR, ENV_VAR, ProtocolEntry, list_protocols, load_protocol, search_path
from protocols.schema import CONDITIONS, Protocol, ProtocolError, parse_protocol
from protocols.trial import KINDS, Trial

__all__ = [
    "BUILTIN_DIR", "CONDITIONS", "ENV_VAR", "KINDS", "ExpandedProtocol", "Protocol", "ProtocolEntry",
    "ProtocolError", "Trial", "list_protocols", "load_protocol", "parse_protocol", "search_path",
]
