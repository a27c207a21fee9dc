import numpy as np

from vgswarm.sim.collisions import CollisionMonitor, body_contacts, obstacle_contacts


def test_sphere_contacts_and_presence():
    pos = np.array([[0.0, 0, 2], [0.35, 0, 2], [5.0, 0, 2]])
    radius = np.array([0.2, 0.2, 0.45])
    contacts = body_contacts(pos, radius, np.ones(3, bool))
    assert contacts[0, 1] and not contacts[0, 2] and not contacts[1, 0]
    assert not body_contacts(pos, radius, np.array([True, False, True])).any()


def test_pillar_contact_respects_height():
    pillars = np.array([[1.0, 0.0, 0.3, 3.0]])
    radius = np.full(2, 0.2)
    low = obstacle_contacts(
        np.array([[0.55, 0, 2.0], [0.55, 0, 3.5]]), radius, np.ones(2, bool), pillars
    )
    assert low[:, 0].tolist() == [True, False]


def test_monitor_counts_onsets_not_contact_steps():
    mon = CollisionMonitor(n_captors=2, n_bodies=3, n_obstacles=1)
    pillars = np.array([[10.0, 0, 0.3, 5.0]])
    radius = np.array([0.2, 0.2, 0.45])
    touching = np.array([[0.0, 0, 2], [0.3, 0, 2], [5.0, 0, 2]])
    apart = np.array([[0.0, 0, 2], [3.0, 0, 2], [5.0, 0, 2]])
    for pos in (apart, touching, touching, touching, apart, touching):
        mon.update(0.0, pos, radius, np.ones(3, bool), pillars)
    assert mon.counts()["captor-captor"] == 2
    mon.update(
        0.0, np.array([[9.6, 0, 2], [4.3, 0, 2], [4.6, 0, 2]]), radius, np.ones(3, bool), pillars
    )
    counts = mon.counts()
    assert counts["captor-obstacle"] == 1 and counts["captor-target"] == 1
    assert mon.captor_collisions() == 4


def test_skipping_the_check_while_apart_never_changes_what_is_counted():
    # Bodies on random walks at bounded speed through a field of pillars: checking only the
    # ticks the monitor cannot rule out gives the same events as checking every step.
    rng = np.random.default_rng(3)
    b, substeps, dt, vmax = 6, 5, 0.01, np.full(6, 3.0)
    radius = np.full(b, 0.3)
    obstacles = np.array([[2.0, 0.0, 0.4, 5.0], [-2.0, 1.0, 0.3, 0.5]])
    present = np.ones(b, dtype=bool)
    every, skipping = CollisionMonitor(4, b, 2), CollisionMonitor(4, b, 2)
    position = rng.uniform(-3, 3, (b, 3)) * [1, 1, 0.2] + [0, 0, 1]
    velocity = np.zeros((b, 3))
    skipped = 0
    for tick in range(400):
        if tick == 200:
            present[2] = False
        check = not skipping.apart_for(position, radius, present, obstacles, vmax * substeps * dt)
        skipped += not check
        for sub in range(substeps):
            velocity = np.clip(velocity + rng.normal(0, 2.0, (b, 3)) * dt, -1.7, 1.7)
            velocity -= 0.2 * position * dt  # stay near the origin
            position = position + velocity * dt
            t = (tick * substeps + sub + 1) * dt
            every.update(t, position, radius, present, obstacles)
            if check:
                skipping.update(t, position, radius, present, obstacles)
    assert len(every.events) > 10
    assert 0 < skipped < 400
    assert skipping.events == every.events
