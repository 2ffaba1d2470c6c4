; Conveyor-belt sorting (SyDeBO, Sec. V-B).
; Rendered by sydebo.symbolic.domains for the boxes listed as constants; do not edit by hand.
(define (domain conveyor-belt-sorting)
  (:requirements :strips :typing)
  (:types
    robot box bin conveyor_belt - object
    normal_box large_box - box
    red_box black_box - normal_box
    normal_bin far_bin - bin
  )
  (:constants
    box_0 box_3 box_7 - red_box
    box_1 box_2 box_5 box_6 box_8 - black_box
    box_4 - large_box
  )
  (:predicates
    (free ?r - robot)
    (ready-to-move ?r - robot)
    (holding ?r - robot ?b - box)
    (moved-to-object-top ?r - robot ?b - box)
    (moved-to-object-side ?r - robot ?b - box)
    (unobstructed ?b1 - box ?b2 - box)
    (moved-to-bin ?r - robot ?b - box ?bin - bin)
    (moved-to-push ?r - robot ?b - box ?bin - bin)
    (on ?b - box ?cb - conveyor_belt)
    (in ?b - box ?bin - bin)
  )
  (:action move-to-object-top
    :parameters (?r - robot ?b - normal_box ?cb - conveyor_belt)
    :precondition (and
      (free ?r)
      (ready-to-move ?r)
      (on ?b ?cb)
      (unobstructed ?b box_0)
      (unobstructed ?b box_1)
      (unobstructed ?b box_2)
      (unobstructed ?b box_3)
      (unobstructed ?b box_4)
      (unobstructed ?b box_5)
      (unobstructed ?b box_6)
      (unobstructed ?b box_7)
      (unobstructed ?b box_8)
    )
    :effect (and
      (moved-to-object-top ?r ?b)
      (not (ready-to-move ?r))
      (not (on ?b ?cb))
    ))
  (:action grasp-top
    :parameters (?r - robot ?b - normal_box)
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
      (not (free ?r))
      (not (moved-to-object-top ?r ?b))
    ))
  (:action move-to-object-side
    :parameters (?r - robot ?b - normal_box ?cb - conveyor_belt)
    :precondition (and
      (free ?r)
      (ready-to-move ?r)
      (on ?b ?cb)
      (unobstructed ?b box_0)
      (unobstructed ?b box_1)
      (unobstructed ?b box_2)
      (unobstructed ?b box_3)
      (unobstructed ?b box_4)
      (unobstructed ?b box_5)
      (unobstructed ?b box_6)
      (unobstructed ?b box_7)
      (unobstructed ?b box_8)
    )
    :effect (and
      (moved-to-object-side ?r ?b)
      (not (ready-to-move ?r))
      (not (on ?b ?cb))
    ))
  (:action grasp-side
    :parameters (?r - robot ?b - normal_box)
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
      (not (free ?r))
      (not (moved-to-object-side ?r ?b))
    ))
  (:action move-to-bin
    :parameters (?r - robot ?b - normal_box ?bin - normal_bin)
    :precondition (and
      (holding ?r ?b)
      (ready-to-move ?r)
    )
    :effect (and
      (moved-to-bin ?r ?b ?bin)
      (not (ready-to-move ?r))
    ))
  (:action release
    :parameters (?r - robot ?b - normal_box ?bin - normal_bin)
    :precondition (and
      (holding ?r ?b)
      (moved-to-bin ?r ?b ?bin)
    )
    :effect (and
      (free ?r)
      (ready-to-move ?r)
      (in ?b ?bin)
      (not (holding ?r ?b))
      (not (moved-to-bin ?r ?b ?bin))
    ))
  (:action throw
    :parameters (?r - robot ?b - normal_box ?bin - far_bin)
    :precondition (and
      (holding ?r ?b)
      (ready-to-move ?r)
    )
    :effect (and
      (free ?r)
      (in ?b ?bin)
      (not (holding ?r ?b))
    ))
  (:action move-to-push
    :parameters (?r - robot ?b - large_box ?bin - normal_bin ?cb - conveyor_belt)
    :precondition (and
      (free ?r)
      (ready-to-move ?r)
      (on ?b ?cb)
      (unobstructed ?b box_0)
      (unobstructed ?b box_1)
      (unobstructed ?b box_2)
      (unobstructed ?b box_3)
      (unobstructed ?b box_4)
      (unobstructed ?b box_5)
      (unobstructed ?b box_6)
      (unobstructed ?b box_7)
      (unobstructed ?b box_8)
    )
    :effect (and
      (moved-to-push ?r ?b ?bin)
      (not (ready-to-move ?r))
      (not (on ?b ?cb))
    ))
  (:action push
    :parameters (?r - robot ?b - large_box ?bin - normal_bin)
    :precondition (and
      (free ?r)
      (moved-to-push ?r ?b ?bin)
    )
    :effect (and
      (in ?b ?bin)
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
      (not (moved-to-push ?r ?b ?bin))
    ))
)
