"""Sequence logs (MCAP): the schema (``schema``), the reader (``reader``, with ROS 2
decoding in ``ros2`` and frame assembly in ``assemble``), the writer (``writer``) and
``info`` (what a log holds, without decoding images)."""
