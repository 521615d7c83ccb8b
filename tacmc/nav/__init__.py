"""Navigation: the master and slave INSs.

Enters: measured increments (rad, m/s per IMU step) and an initial attitude / velocity /
position. Leaves: each INS's attitude quaternion (body → ENU), velocity (m/s, ENU) and
position — :mod:`strapdown` (quaternion attitude, coning and sculling, Coriolis and
gravity) and :mod:`platform` (a platform master modelled as truth plus its error
characteristics).
"""
