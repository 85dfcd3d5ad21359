"""The five boards, each a periodic task on ``base.Board``: master, two motor slaves, HMI, and
(in ``plant.board``) the plant that stands in for the physical world."""
