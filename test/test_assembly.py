"""EpisodeAssembler (mpr_ros/episodes.py), plain pytest: complete episodes from records in any order."""
import numpy as np

from mpr_ros.episodes import EpisodeAssembler

T = 3  # steps per episode


def records(episode, label="d=0.3"):
    """The records of one episode in the order the bridge publishes them."""
    out = [("start", episode, label, T)]
    for t in range(T + 1):
        out.append(("obs", episode, t, np.full(2, 10 * episode + t)))
        if t < T:
            out.append(("joint", episode, t, t % 5, (t + 1) % 5))
    out.append(("end", episode, T, "complete", float(episode)))
    return out


def feed(assembler, recs, source=""):
    for kind, episode, *rest in recs:
        {"start": assembler.start, "obs": assembler.observation, "joint": assembler.joint_action,
         "end": assembler.end}[kind](episode, *rest, source=source)
    return assembler.take()


def test_records_in_any_order_across_topics_make_the_episode():
    recs = records(4)
    rng = np.random.default_rng(0)
    for _ in range(5):
        order = [recs[i] for i in rng.permutation(len(recs))]
        events = [i for i, r in enumerate(order) if r[0] in ("start", "end")]
        # start and end share the episode topic, which arrives in order
        order[events[0]], order[events[1]] = recs[0], recs[-1]
        done = feed(EpisodeAssembler(2), order)
        assert len(done) == 1
        e = done[0]
        assert (e.label, e.episode_id) == ("d=0.3", 4)
        np.testing.assert_array_equal(e.obs[:, 0], [40, 41, 42, 43])
        np.testing.assert_array_equal(e.actions, [0, 1, 2])
        np.testing.assert_array_equal(e.opponent_actions, [1, 2, 3])


def test_a_whole_later_episode_before_the_last_steps_of_an_earlier_one_loses_nothing():
    """What a live recorder wrote (bags/push_sampling): episode 9's start and end came before the last step
    messages of episode 8, because its executor took the episode topic ahead of the step topics."""
    eight, nine = records(8), records(9)
    events_nine = [r for r in nine if r[0] in ("start", "end")]
    steps_nine = [r for r in nine if r[0] not in ("start", "end")]
    order = eight[:4] + [eight[-1]] + events_nine + eight[4:-1] + steps_nine
    a = EpisodeAssembler(2)
    done = feed(a, order)
    assert sorted(e.episode_id for e in done) == [8, 9]
    assert a.counters["episodes_complete"] == 2 and "rejected" not in a.counters and not a.pending


def test_aborted_overflowing_and_repeated_records_are_counted_and_dropped():
    a = EpisodeAssembler(2, max_pending=2)
    # an aborted episode is dropped at its end; what comes for it later is rejected
    feed(a, records(0)[:3] + [("end", 0, 1, "aborted", None)])
    assert a.observation(0, 2, np.zeros(2)) is not None
    # three episodes waiting for records: the oldest goes when the third arrives
    feed(a, records(1)[:2] + records(2)[:2] + records(3)[:2])
    assert ("", 1) not in a.pending and set(a.pending) == {("", 2), ("", 3)}
    assert a.joint_action(1, 0, 0, 0) is not None
    # duplicates and steps beyond the episode
    assert a.observation(2, 0, np.zeros(2)) is not None
    assert a.observation(2, T + 1, np.zeros(2)) is not None
    assert a.observation(2, 1, np.zeros(3)) is not None
    assert a.counters["episodes_incomplete"] == 2  # episode 0 aborted, episode 1 pushed out
    assert a.counters["rejected_unknown_episode"] == 2
    assert a.counters["rejected_duplicate_step"] == 1
    assert a.counters["rejected_bad_step"] == 1 and a.counters["rejected_wrong_length"] == 1
    assert not a.take()


def test_two_sources_with_the_same_episode_ids_interleaved_make_two_complete_episodes_each():
    """A fleet: two bridges number their episodes alike; (source, episode) keeps them apart."""
    a = EpisodeAssembler(2)
    streams = {src: [r for e in (0, 1) for r in records(e, label)]
               for src, label in (("/robot1", "d=0.1"), ("/robot2", "d=1"))}
    # alternate record by record, the second source's values shifted so that a mix-up would show
    done = []
    for i in range(max(map(len, streams.values()))):
        for src, recs in streams.items():
            if i < len(recs):
                kind, episode, *rest = recs[i]
                if kind == "obs" and src == "/robot2":
                    rest = [rest[0], rest[1] + 1000]
                done += feed(a, [(kind, episode, *rest)], source=src)
    assert sorted((e.source, e.episode_id, e.label) for e in done) == [
        ("/robot1", 0, "d=0.1"), ("/robot1", 1, "d=0.1"), ("/robot2", 0, "d=1"), ("/robot2", 1, "d=1")]
    for e in done:
        shift = 1000 if e.source == "/robot2" else 0
        np.testing.assert_array_equal(e.obs[:, 0], 10 * e.episode_id + np.arange(T + 1) + shift)
        np.testing.assert_array_equal(e.actions, [0, 1, 2])
    assert a.counters["episodes_complete"] == 4 and "rejected" not in a.counters and not a.pending


def test_each_source_keeps_its_own_window_of_pending_episodes():
    a = EpisodeAssembler(2, max_pending=2)
    for src in ("/robot1", "/robot2"):
        feed(a, records(0)[:2] + records(1)[:2], source=src)
    assert len(a.pending) == 4 and not a.counters["episodes_incomplete"]
    feed(a, records(2)[:2], source="/robot1")  # the third of /robot1 pushes out /robot1's oldest only
    assert ("/robot1", 0) not in a.pending and ("/robot2", 0) in a.pending
    assert a.counters["episodes_incomplete"] == 1


def test_a_restarted_source_drops_the_episode_it_was_killed_in_and_its_new_run_assembles():
    """A bridge killed in episode 2 and started again numbers from 0 anew: the episode it was killed in is
    dropped and counted, its new run's episodes are assembled, and another source loses nothing."""
    a = EpisodeAssembler(2)
    first = feed(a, records(0) + records(1) + records(2)[:5], source="/robot1")
    other = feed(a, records(0) + records(1), source="/robot2")
    again = feed(a, records(0) + records(1), source="/robot1")
    assert [e.episode_id for e in first] == [0, 1] and [e.episode_id for e in again] == [0, 1]
    assert [(e.source, e.episode_id) for e in other] == [("/robot2", 0), ("/robot2", 1)]
    assert a.counters["episodes_abandoned"] == 1 and a.counters["source_restarts"] == 1
    assert a.counters["episodes_complete"] == 6 and "rejected" not in a.counters and not a.pending
