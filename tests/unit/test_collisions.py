import numpy as np

from reference.vehicles import ContactMonitor
from vgswarm.compiled.vehicles import EVENT_KINDS, Contacts, apart_for, record_contacts
from vgswarm.sim.collisions import CollisionEvent, CollisionMonitor


class Watch:
    """The compiled contact checks on a CollisionMonitor's tables."""

    def __init__(self, n_captors, b, k):
        self.monitor = CollisionMonitor(n_captors, b, k)
        self.table = np.zeros((1, 4), dtype=np.int64)

    def contacts(self, radius, present, obstacles):
        m = self.monitor
        return Contacts(radius, present, obstacles, m.obst, m.n_captors)

    def update(self, time_s, position, radius, present, obstacles):
        contacts = self.contacts(radius, present, obstacles)
        m = self.monitor
        m.touching, self.table, count = record_contacts(contacts, m.touching, position, 0,
                                                        self.table, 0)  # fmt: skip
        for _, kind, a, b in self.table[:count].tolist():
            m.events.append(CollisionEvent(time_s, EVENT_KINDS[kind], a, b))

    def apart_for(self, position, radius, present, obstacles, reach):
        contacts = self.contacts(radius, present, obstacles)
        return apart_for(contacts, self.monitor.touching, position, reach)


def test_sphere_contacts_and_presence():
    pos = np.array([[0.0, 0, 2], [0.35, 0, 2], [5.0, 0, 2]])
    radius = np.array([0.2, 0.2, 0.45])
    w = Watch(3, 3, 0)
    w.update(0.0, pos, radius, np.ones(3, bool), np.zeros((0, 4)))
    assert w.monitor.touching.tolist() == [0 * 3 + 1]  # bodies 0 and 1 only
    w = Watch(3, 3, 0)
    w.update(0.0, pos, radius, np.array([True, False, True]), np.zeros((0, 4)))
    assert not w.monitor.touching.size and not w.monitor.events


def test_pillar_contact_respects_height():
    pillars = np.array([[1.0, 0.0, 0.3, 3.0]])
    w = Watch(2, 2, 1)
    w.update(0.0, np.array([[0.55, 0, 2.0], [0.55, 0, 3.5]]), np.full(2, 0.2), np.ones(2, bool),
             pillars)  # fmt: skip
    assert w.monitor.obst[:, 0].tolist() == [True, False]


def test_monitor_counts_onsets_not_contact_steps():
    w = Watch(2, 3, 1)
    mon = w.monitor
    pillars = np.array([[10.0, 0, 0.3, 5.0]])
    radius = np.array([0.2, 0.2, 0.45])
    touching = np.array([[0.0, 0, 2], [0.3, 0, 2], [5.0, 0, 2]])
    apart = np.array([[0.0, 0, 2], [3.0, 0, 2], [5.0, 0, 2]])
    for pos in (apart, touching, touching, touching, apart, touching):
        w.update(0.0, pos, radius, np.ones(3, bool), pillars)
    assert mon.counts()["captor-captor"] == 2
    w.update(
        0.0, np.array([[9.6, 0, 2], [4.3, 0, 2], [4.6, 0, 2]]), radius, np.ones(3, bool), pillars
    )
    counts = mon.counts()
    assert counts["captor-obstacle"] == 1 and counts["captor-target"] == 1
    assert mon.captor_collisions() == 4


def test_skipping_the_check_while_apart_never_changes_what_is_counted():
    # Bodies on random walks at bounded speed through a field of pillars: checking only the
    # ticks the monitor cannot rule out gives the same events as checking every step, and the
    # same as the dense reference.
    rng = np.random.default_rng(3)
    b, substeps, dt, vmax = 6, 5, 0.01, np.full(6, 3.0)
    radius = np.full(b, 0.3)
    obstacles = np.array([[2.0, 0.0, 0.4, 5.0], [-2.0, 1.0, 0.3, 0.5]])
    present = np.ones(b, dtype=bool)
    every, skipping, dense = Watch(4, b, 2), Watch(4, b, 2), ContactMonitor(4, b, 2)
    position = rng.uniform(-3, 3, (b, 3)) * [1, 1, 0.2] + [0, 0, 1]
    velocity = np.zeros((b, 3))
    skipped = 0
    for tick in range(400):
        if tick == 200:
            present[2] = False
        reach = vmax * substeps * dt
        check = not skipping.apart_for(position, radius, present, obstacles, reach)
        assert check == (not dense.apart_for(position, radius, present, obstacles, reach))
        skipped += not check
        for sub in range(substeps):
            velocity = np.clip(velocity + rng.normal(0, 2.0, (b, 3)) * dt, -1.7, 1.7)
            velocity -= 0.2 * position * dt  # stay near the origin
            position = position + velocity * dt
            t = (tick * substeps + sub + 1) * dt
            every.update(t, position, radius, present, obstacles)
            dense.update(t, position, radius, present, obstacles)
            if check:
                skipping.update(t, position, radius, present, obstacles)
    assert len(every.monitor.events) > 10
    assert 0 < skipped < 400
    assert skipping.monitor.events == every.monitor.events == dense.events


def test_contacts_in_a_crowd_match_the_dense_reference():
    # Many bodies, some absent, on random walks in a small box: onsets found through the
    # cube grid are those of every pair, in the same order.
    rng = np.random.default_rng(5)
    b = 60
    radius = rng.uniform(0.1, 0.5, b)
    obstacles = np.array([[0.0, 0.0, 0.5, 2.0]])
    present = rng.random(b) < 0.9
    grid, dense = Watch(50, b, 1), ContactMonitor(50, b, 1)
    position = rng.uniform(-4, 4, (b, 3))
    for step in range(200):
        position = position + rng.normal(0, 0.15, (b, 3))
        if step == 100:
            present[:5] = ~present[:5]
        grid.update(step * 0.01, position, radius, present, obstacles)
        dense.update(step * 0.01, position, radius, present, obstacles)
    assert len(dense.events) > 50
    assert grid.monitor.events == dense.events
