;; The paper's three-object example (Fig. 4): robot x, objects a, b, c; b obstructs a, every other
;; (unobstructed ...) fact is true. a and c are sub-goals (red, to the goal table); b is in the way only.
;; Pruning (free x), (ready-to-move x) and the true unobstructed facts leaves two components: {a, b}, {c}.
(define (problem fig4-three-objects)
  (:domain object-sorting)
  (:objects
    x - robot
    start - init_table
    goal - goal_table
    aside - free_table
  )
  (:init
    (free x)
    (ready-to-move x)
    (on a start)
    (on b start)
    (on c start)
    (unobstructed a a)
    ;(unobstructed a b)
    (unobstructed a c)
    (unobstructed b a)
    (unobstructed b b)
    (unobstructed b c)
    (unobstructed c a)
    (unobstructed c b)
    (unobstructed c c)
  )
  (:goal (and
    (on a goal)
    (on c goal)
  ))
)
