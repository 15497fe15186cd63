"""Bags in rosbag2's Jazzy MCAP layout: writer, reader (with crash recovery), episodes for training.

    from msg_bridge.bag import BagWriter, BagReader, load_episodes
"""
from msg_bridge.bag.episodes import (BagEpisodes, BagSpec, EpisodeSet, expand, load_episodes, read_bag,
                                     read_spec)
from msg_bridge.bag.reader import BagReader, RawMessage, Recovery, TopicInfo
from msg_bridge.bag.writer import BagWriter, WriterStats
from msg_bridge.errors import BagError

__all__ = ["BagEpisodes", "BagSpec", "EpisodeSet", "expand", "load_episodes", "read_bag", "read_spec",
           "BagReader", "RawMessage", "Recovery", "TopicInfo", "BagWriter", "WriterStats", "BagError"]
