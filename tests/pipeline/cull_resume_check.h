// The kill-and-resume check of train-cull, shared by its one-object and --all-objects
// tests: a run "killed" one step into its second epoch, then resumed, gives exactly the
// losses of the uninterrupted run.
#pragma once

#include <gtest/gtest.h>

#include <string>

#include "nn/io/tensor_file.h"
#include "pipeline/checkpoint.h"
#include "pipeline/train_cull.h"

namespace cullnet::test {

// `full`: the finished two-epoch run of `o` (o.out_dir elsewhere); the resumed run writes
// to `resumed_dir`.
inline void expect_cull_resume_is_exact(const pipeline::CullTrainResult& full,
                                        pipeline::CullTrainOptions o,
                                        const std::string& resumed_dir) {
  ASSERT_TRUE(full.finished);
  const size_t per_epoch = full.losses.size() / 2;
  o.out_dir = resumed_dir;
  o.max_iterations = static_cast<int64_t>(per_epoch) + 1;  // "killed" one step into epoch 1
  pipeline::train_cull(o);
  EXPECT_EQ(pipeline::read_counters(nn::load_tensor_file(o.out_dir + "/cullnet_checkpoint.cnt"),
                                    "ck", "cullnet")
                .iteration,
            static_cast<int64_t>(per_epoch));
  o.max_iterations = -1;
  o.resume = true;
  const pipeline::CullTrainResult rest = pipeline::train_cull(o);
  ASSERT_EQ(rest.losses.size(), full.losses.size() - per_epoch);
  for (size_t i = 0; i < rest.losses.size(); ++i)
    EXPECT_EQ(rest.losses[i], full.losses[per_epoch + i]) << "step " << per_epoch + i + 1;
}

}  // namespace cullnet::test
