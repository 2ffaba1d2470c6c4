; Object sorting in clutter (SyDeBO, Sec. V-A).
; Rendered by sydebo.symbolic.domains for the boxes listed as constants; do not edit by hand.
(define (domain object-sorting)
  (:requirements :strips :typing)
  (:types
    robot box table - object
    red_box black_box - box
    init_table goal_table free_table - table
  )
  (:constants
    a c - red_box
    b - black_box
  )
  (:predicates
    (free ?r - robot)
    (ready-to-move ?r - robot)
    (holding ?r - robot ?b - box)
    (moved-to-object-top ?r - robot ?b - box)
    (moved-to-object-side ?r - robot ?b - box)
    (unobstructed ?b1 - box ?b2 - box)
    (moved-to-table ?r - robot ?b - box ?t - table)
    (on ?b - box ?t - table)
  )
  (:action move-to-object-top
    :parameters (?r - robot ?b - box ?t - init_table)
    :precondition (and
      (free ?r)
      (ready-to-move ?r)
      (on ?b ?t)
      (unobstructed ?b a)
      (unobstructed ?b b)
      (unobstructed ?b c)
    )
    :effect (and
      (moved-to-object-top ?r ?b)
      (not (ready-to-move ?r))
      (not (on ?b ?t))
    ))
  (:action grasp-top
    :parameters (?r - robot ?b - box)
    :precondition (and
      (free ?r)
      (moved-to-object-top ?r ?b)
    )
    :effect (and
      (holding ?r ?b)
      (ready-to-move ?r)
      (unobstructed a ?b)
      (unobstructed b ?b)
      (unobstructed c ?b)
      (not (free ?r))
      (not (moved-to-object-top ?r ?b))
    ))
  (:action move-to-object-side
    :parameters (?r - robot ?b - box ?t - init_table)
    :precondition (and
      (free ?r)
      (ready-to-move ?r)
      (on ?b ?t)
      (unobstructed ?b a)
      (unobstructed ?b b)
      (unobstructed ?b c)
    )
    :effect (and
      (moved-to-object-side ?r ?b)
      (not (ready-to-move ?r))
      (not (on ?b ?t))
    ))
  (:action grasp-side
    :parameters (?r - robot ?b - box)
    :precondition (and
      (free ?r)
      (moved-to-object-side ?r ?b)
    )
    :effect (and
      (holding ?r ?b)
      (ready-to-move ?r)
      (unobstructed a ?b)
      (unobstructed b ?b)
      (unobstructed c ?b)
      (not (free ?r))
      (not (moved-to-object-side ?r ?b))
    ))
  (:action move-to-goal-table
    :parameters (?r - robot ?b - red_box ?t - goal_table)
    :precondition (and
      (holding ?r ?b)
      (ready-to-move ?r)
    )
    :effect (and
      (moved-to-table ?r ?b ?t)
      (not (ready-to-move ?r))
    ))
  (:action move-to-free-table
    :parameters (?r - robot ?b - black_box ?t - free_table)
    :precondition (and
      (holding ?r ?b)
      (ready-to-move ?r)
    )
    :effect (and
      (moved-to-table ?r ?b ?t)
      (not (ready-to-move ?r))
    ))
  (:action release
    :parameters (?r - robot ?b - box ?t - table)
    :precondition (and
      (holding ?r ?b)
      (moved-to-table ?r ?b ?t)
    )
    :effect (and
      (free ?r)
      (ready-to-move ?r)
      (on ?b ?t)
      (not (holding ?r ?b))
      (not (moved-to-table ?r ?b ?t))
    ))
)
