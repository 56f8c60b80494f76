injection_min_top_share: 0.8  # the ambiguity gate (filter/particle_filter.py, FilterConfig); chosen on tuning seeds 0-39
