"""The Sony AIBO (Tekkotsu remote-control protocol) adapter and simulator: not written yet.

Planned in issue 3; it will implement :class:`bite.robots.Driver`. Nothing here runs today.
"""

__all__: list[str] = []
