"""Plants behind one interface (:class:`plant.base.Plant`): PyBullet arms and FMUs."""
