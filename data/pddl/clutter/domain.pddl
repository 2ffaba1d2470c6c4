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
    box_0 box_5 - red_box
    box_1 box_2 box_3 box_4 box_6 box_7 box_8 box_9 box_10 - black_box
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
      (unobstructed ?b box_0)
      (unobstructed ?b box_1)
      (unobstructed ?b box_2)
      (unobstructed ?b box_3)
      (unobstructed ?b box_4)
      (unobstructed ?b box_5)
      (unobstructed ?b box_6)
      (unobstructed ?b box_7)
      (unobstructed ?b box_8)
      (unobstructed ?b box_9)
      (unobstructed ?b box_10)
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
      (unobstructed box_0 ?b)
      (unobstructed box_1 ?b)
      (unobstructed box_2 ?b)
      (unobstructed box_3 ?b)
      (unobstructed box_4 ?b)
      (unobstructed box_5 ?b)
      (unobstructed box_6 ?b)
      (unobstructed box_7 ?b)
      (unobstructed box_8 ?b)
      (unobstructed box_9 ?b)
      (unobstructed box_10 ?b)
      (not (free ?r))
      (not (moved-to-object-top ?r ?b))
    ))
  (:action move-to-object-side
    :parameters (?r - robot ?b - box ?t - init_table)
    :precondition (and
      (free ?r)
      (ready-to-move ?r)
      (on ?b ?t)
      (unobstructed ?b box_0)
      (unobstructed ?b box_1)
      (unobstructed ?b box_2)
      (unobstructed ?b box_3)
      (unobstructed ?b box_4)
      (unobstructed ?b box_5)
      (unobstructed ?b box_6)
      (unobstructed ?b box_7)
      (unobstructed ?b box_8)
      (unobstructed ?b box_9)
      (unobstructed ?b box_10)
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
      (unobstructed box_0 ?b)
      (unobstructed box_1 ?b)
      (unobstructed box_2 ?b)
      (unobstructed box_3 ?b)
      (unobstructed box_4 ?b)
      (unobstructed box_5 ?b)
      (unobstructed box_6 ?b)
      (unobstructed box_7 ?b)
      (unobstructed box_8 ?b)
      (unobstructed box_9 ?b)
      (unobstructed box_10 ?b)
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
